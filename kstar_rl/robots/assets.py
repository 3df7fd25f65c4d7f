"""Locate robot description files inside installed packages, and cache generated descriptions.

No path of any particular machine is stored: packages are found through their metadata at run
time, and generated files go to a per-user cache directory (``KSTAR_RL_CACHE`` overrides it).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import os
import tempfile
from pathlib import Path


class MissingRobotAssetsError(ImportError):
    """Raised when the package that ships a robot's description is not installed."""


def panda_description_dir() -> Path:
    """The Franka Panda description shipped by example-robot-data (URDF, SRDF, meshes)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise MissingRobotAssetsError(
            "The Panda description comes from the 'example-robot-data' package, which is not "
            "installed: pip install example-robot-data"
        ) from err
    path = Path(
        str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots/panda_description"))
    )
    if not (path / "urdf" / "panda.urdf").is_file():
        raise MissingRobotAssetsError(f"example-robot-data is installed but {path} has no urdf/")
    return path


def aloha_assets_dir() -> Path:
    """The ViperX 300s MJCF and meshes shipped by gym-aloha (the ``aloha`` extra)."""
    spec = importlib.util.find_spec("gym_aloha")
    if spec is None or spec.origin is None:
        raise MissingRobotAssetsError(
            "The ALOHA robot (two ViperX 300s) needs gym-aloha's assets, which are not "
            "installed: pip install 'kstar-rl[aloha]' (or pip install gym-aloha)"
        )
    path = Path(spec.origin).parent / "assets"
    if not (path / "vx300s_left.xml").is_file():
        raise MissingRobotAssetsError(f"gym-aloha is installed but {path} has no vx300s_left.xml")
    return path


def cache_dir() -> Path:
    """Directory for generated description files (created on first use)."""
    root = os.environ.get("KSTAR_RL_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(Path.home(), ".cache"), "kstar_rl"
    )
    path = Path(root) / "robots"
    path.mkdir(parents=True, exist_ok=True)
    return path


def write_cached(stem: str, suffix: str, text: str) -> Path:
    """Write ``text`` to a content-addressed file in the cache; atomic, safe across processes."""
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = cache_dir() / f"{stem}-{digest}{suffix}"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{stem}-", suffix=suffix)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return path
