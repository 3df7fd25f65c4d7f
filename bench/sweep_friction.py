"""sweep_dustpan's expert by broom-head friction, contact physics only and with the grasp assist.

    python bench/sweep_friction.py [--episodes 20] [--frictions 0.3 0.15 0.1 0.05]

The head's friction on the table decides whether the broom twists in the Panda's pinch (about
5 N per finger on the 11 mm handle); this is the measurement behind the task's default.
Seeds 0..N-1. Prints successes, mean dirt cubes in the pan, and the broom's final yaw error.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.task import yaw_of
from kstar_rl.envs.tasks.sweep_dustpan import SweepDustpan


def measure(friction: float, assist: bool, episodes: int) -> tuple[int, float, float]:
    env = BimanualEnv(SweepDustpan(grasp_assist=assist, head_friction=friction))
    expert = make_expert(env)
    wins, cubes, twist = 0, [], []
    for seed in range(episodes):
        wins += rollout(env, expert, seed).success
        cubes.append(env.task.dirt_in_pan(env.data).sum())
        twist.append(abs(np.degrees(yaw_of(env.task.object_state(env.data)[0, 3:]))))
    env.close()
    return wins, float(np.mean(cubes)), float(np.median(twist))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--frictions", type=float, nargs="+", default=[0.3, 0.15, 0.1, 0.05])
    args = parser.parse_args()
    print(
        "| head friction | grasp | success | cubes in pan (mean) | broom yaw at end (median, deg) |"
    )
    print("|---|---|---|---|---|")
    for friction in args.frictions:
        for assist in (False, True):
            wins, cubes, twist = measure(friction, assist, args.episodes)
            grasp = "assist (weld on close)" if assist else "contact only"
            print(
                f"| {friction} | {grasp} | {wins}/{args.episodes} | {cubes:.1f} | {twist:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
