"""Render each task's start and end frames (expert rollout) to docs/images/<task>.png.

    python recipes/render_tasks.py [--tasks lift_ball] [--seed 0] [--out docs/images]

Each picture: front and overhead views at reset (top row) and after the expert (bottom row).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from PIL import Image

from kstar_rl.envs import TASKS, BimanualEnv, CameraConfig
from kstar_rl.envs.cameras import CameraRig
from kstar_rl.envs.experts import make_expert, rollout

VIEWS = ("front", "left_shoulder")


def render_task(
    task: str, seed: int, size: tuple[int, int] = (240, 320)
) -> tuple[np.ndarray, bool]:
    env = BimanualEnv(task)
    rig = CameraRig(env.model, CameraConfig(VIEWS, *size))
    env.reset(seed=seed)
    start = np.concatenate([rig.render(env.data)["rgb"][v] for v in VIEWS], axis=1)
    episode = rollout(env, make_expert(env), seed)
    end = np.concatenate([rig.render(env.data)["rgb"][v] for v in VIEWS], axis=1)
    rig.close()
    env.close()
    return np.concatenate([start, end], axis=0), episode.success


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/images"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        picture, success = render_task(task, args.seed)
        path = args.out / f"{task}.png"
        Image.fromarray(picture).save(path, optimize=True)
        print(f"{task}: expert success={success}; start (top) and end (bottom) -> {path}")


if __name__ == "__main__":
    main()
