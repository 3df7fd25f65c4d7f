"""Every ```python block of the README and docs runs as written, so the docs cannot drift from
the code. The blocks run in a fresh process (workers spawn from it) inside a folder holding
the files they name (a two-episode data/demos/lift_ball.zarr, a two-step training run); where
a block trains or evaluates at full scale, the test swaps named numbers for tiny ones, and
each swapped text must still be in the block, so a changed block fails until this file says
how to run it small."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.training import TrainSettings, train

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").rglob("*.md"))]
# (document, first line of the block's code) -> {text in the block: what runs instead}
SMALL = {
    # one worker here; two spawned workers (what the block's guard is for) under test-all
    ("docs/api.md", "import torch"): {
        "EvalSettings(workers=2,": "EvalSettings(workers=1,",
        '"lift_ball", 20, settings': '"lift_ball", 1, settings',
    },
    ("docs/policy.md", "from kstar_rl.data.collection import CollectionConfig, collect"): {
        '"lift_ball", 100, seen': '"lift_ball", 1, seen',
        'preset="image_cpu", device="auto"': (
            'preset="image_cpu", device="auto", steps=2, batch_size=2, warmup_steps=1'
        ),
        "episodes=100, workers=2": "episodes=1, workers=1",
    },
}
SLOW = {("docs/policy.md", "from kstar_rl.data.collection import CollectionConfig, collect")}

RUNNER = """
import json, sys, time, traceback

if __name__ == "__main__":
    failures = {}
    for name, code in json.load(open(sys.argv[1])):
        started = time.perf_counter()
        try:
            exec(compile(code, name, "exec"), {"__name__": "__main__"})
        except BaseException:
            failures[name] = traceback.format_exc()
        print(f"{name}: {time.perf_counter() - started:.1f} s", file=sys.stderr)
    json.dump(failures, open(sys.argv[2], "w"))
"""


def code_blocks() -> list[tuple[str, str, str]]:
    """(document, "document:line", code) of every python block."""
    out = []
    for document in DOCUMENTS:
        text = (ROOT / document).read_text()
        for match in re.finditer(r"^```python\n(.*?)^```", text, flags=re.S | re.M):
            line = text[: match.start()].count("\n") + 2
            out.append((document, f"{document}:{line}", match.group(1)))
    return out


def runnable(document: str, code: str, swaps: dict | None = None) -> str:
    first = code.strip().splitlines()[0]
    for old, new in (swaps or SMALL).get((document, first), {}).items():
        assert old in code, f"{document}: the block starting {first!r} no longer has {old!r}"
        code = code.replace(old, new)
    return code


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A working folder with what the blocks name: a store and a training run."""
    folder = tmp_path_factory.mktemp("docs")
    store = folder / "data" / "demos" / "lift_ball.zarr"
    collect(str(store), CollectionConfig("lift_ball", 2))
    train(
        TrainSettings(
            store=str(store),
            out_dir=str(folder / "outputs" / "train" / "run1"),
            preset="cpu",
            steps=2,
            batch_size=4,
            warmup_steps=1,
            progress=False,
            eval_videos=0,
        )
    )
    return folder


def run_blocks(project: Path, blocks: list, tmp_path: Path, swaps: dict | None = None) -> dict:
    listing, report = tmp_path / "blocks.json", tmp_path / "failures.json"
    programs = [(name, runnable(doc, code, swaps)) for doc, name, code in blocks]
    listing.write_text(json.dumps(programs))
    runner = tmp_path / "run_blocks.py"
    runner.write_text(RUNNER)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(
        [sys.executable, str(runner), str(listing), str(report)],
        cwd=project,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    print(done.stderr[-2000:])  # each block's time (pytest -s shows it)
    return json.loads(report.read_text())


def test_every_block_is_found_and_every_swap_applies():
    blocks = code_blocks()
    assert len(blocks) >= 7
    firsts = {(doc, code.strip().splitlines()[0]) for doc, _, code in blocks}
    assert set(SMALL) <= firsts, set(SMALL) - firsts  # a swapped block was renamed or removed
    for document, _, code in blocks:
        runnable(document, code)


def test_the_docs_code_blocks_run(project, tmp_path):
    blocks = [b for b in code_blocks() if (b[0], b[2].strip().splitlines()[0]) not in SLOW]
    failures = run_blocks(project, blocks, tmp_path)
    assert not failures, "\n\n".join(f"{name}\n{trace}" for name, trace in failures.items())
    assert (project / "policies" / "lift_ball" / "model.safetensors").is_file()
    assert (project / "data" / "lerobot" / "lift_ball" / "meta" / "info.json").is_file()
    assert (project / "data" / "demos" / "lift_ball_foreign.zarr").is_dir()  # a mapping file


@pytest.mark.slow
def test_the_docs_training_blocks_run(project, tmp_path):
    blocks = [b for b in code_blocks() if (b[0], b[2].strip().splitlines()[0]) in SLOW]
    assert len(blocks) == len(SLOW)
    failures = run_blocks(project, blocks, tmp_path)
    assert not failures, "\n\n".join(f"{name}\n{trace}" for name, trace in failures.items())


@pytest.mark.slow
def test_the_readme_parts_block_runs_with_spawned_workers(project, tmp_path):
    """The "Using the parts" block with two evaluation workers: spawned processes re-import
    the script, which its ``__main__`` guard makes safe."""
    key = ("docs/api.md", "import torch")
    blocks = [b for b in code_blocks() if (b[0], b[2].strip().splitlines()[0]) == key]
    swaps = {key: {'"lift_ball", 20, settings': '"lift_ball", 2, settings'}}
    failures = run_blocks(project, blocks, tmp_path, swaps)
    assert not failures, "\n\n".join(f"{name}\n{trace}" for name, trace in failures.items())
