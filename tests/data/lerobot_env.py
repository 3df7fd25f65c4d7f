"""LeRobot's own environment for tests/data/test_lerobot_package.py: a separate virtual
environment (LeRobot 0.6 needs Python >= 3.12, the project runs on 3.11), made once per machine
and reused while its stamp names the same requirements.

Where: ``$KSTAR_RL_LEROBOT_ENV``, else ``~/.cache/kstar_rl/lerobot-<version>``. The package
index serves torch for Python 3.12 only as its CUDA build, so the environment is about 5.4 GB
(2-3 minutes to install here); point ``KSTAR_RL_LEROBOT_PIP_ARGS`` at a CPU wheel index where
one is reachable. torchcodec (LeRobot's default video backend) loads the system's FFmpeg
libraries: on Debian they are installed with apt when missing (as root).
"""

from __future__ import annotations

import glob
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

LEROBOT = "lerobot[dataset]==0.6.1"
FFMPEG_LIBRARIES = (  # Debian 12's FFmpeg 5.1, which torchcodec 0.11 loads
    "libavcodec59", "libavformat59", "libavutil57", "libavdevice59", "libavfilter8",
    "libswscale6", "libswresample4",
)  # fmt: skip


def base_python() -> str:
    """A Python >= 3.12 interpreter: on PATH, or one of pyenv's versions."""
    candidates = [shutil.which(f"python3.{minor}") for minor in (12, 13)]
    candidates += sorted(glob.glob(os.path.expanduser("~/.pyenv/versions/3.1[2-9]*/bin/python3")))
    for candidate in filter(None, candidates):
        probe = subprocess.run(
            [candidate, "-c", "import sys; print(sys.version_info >= (3, 12))"],
            capture_output=True,
            text=True,
        )
        if probe.returncode == 0 and probe.stdout.strip() == "True":
            return candidate
    raise RuntimeError(
        "LeRobot 0.6 needs Python >= 3.12 and none was found (python3.12 on PATH or under "
        "~/.pyenv/versions): install one to run the LeRobot checks"
    )


def _ffmpeg_libraries() -> None:
    if glob.glob("/usr/lib/*/libavutil.so.5[7-9]*") or not shutil.which("apt-get"):
        return
    if os.geteuid() != 0:
        raise RuntimeError(
            f"torchcodec needs FFmpeg's libraries: apt-get install {' '.join(FFMPEG_LIBRARIES)}"
        )
    apt = ["apt-get", "install", "-y", "-qq", "--no-install-recommends", *FFMPEG_LIBRARIES]
    if subprocess.run(apt, capture_output=True).returncode != 0:
        subprocess.run(["apt-get", "update", "-qq"], check=True)
        subprocess.run(apt, check=True)


def lerobot_python() -> Path:
    """The interpreter of LeRobot's environment, created on first use."""
    root = Path(
        os.environ.get("KSTAR_RL_LEROBOT_ENV")
        or Path.home() / ".cache" / "kstar_rl" / f"lerobot-{LEROBOT.split('==')[1]}"
    )
    python, stamp = root / "bin" / "python", root / ".kstar-rl-installed"
    extra = shlex.split(os.environ.get("KSTAR_RL_LEROBOT_PIP_ARGS", ""))
    wanted = " ".join([LEROBOT, *extra])
    _ffmpeg_libraries()
    if python.exists() and stamp.exists() and stamp.read_text() == wanted:
        return python
    shutil.rmtree(root, ignore_errors=True)
    subprocess.run([base_python(), "-m", "venv", str(root)], check=True)
    install = [str(python), "-m", "pip", "install", "--quiet", *extra, LEROBOT]
    result = subprocess.run(install, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"installing {LEROBOT} failed:\n{result.stdout}\n{result.stderr}")
    stamp.write_text(wanted)
    return python


if __name__ == "__main__":  # python tests/data/lerobot_env.py: make it ahead of the tests
    print(lerobot_python(), file=sys.stdout)
