"""Render each task's start and end frames (expert rollout) to docs/images/<task>.png.

    python recipes/render_tasks.py [--tasks lift_ball] [--seed 0] [--out docs/images]

Each picture: front and overhead views at reset (top row) and after the expert (bottom).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from PIL import Image

import kstar_rl  # noqa: F401  (headless rendering default before mujoco loads)
from kstar_rl.envs import TASKS
from kstar_rl.envs.pictures import episode_picture


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        picture, success = episode_picture(task, args.seed)
        path = args.out / f"{task}.png"
        Image.fromarray(picture).save(path, optimize=True)
        print(f"{task}: expert success={success}; start (top) and end (bottom) -> {path}")


if __name__ == "__main__":
    main()
