"""How well keyframe discovery recovers the keyframes the experts commanded (docs/data.md).

    python bench/keyframes.py [--episodes 20]

Per task over seeds 0..N-1: commanded and discovered keyframes per episode, the frame offset
of the discovered keyframe nearest to each commanded one, and how many discovered keyframes
match no commanded one (extra) within 10 frames.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from kstar_rl.data import discover_keyframes
from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import EXPERTS, make_expert, rollout

MATCH_FRAMES = 10


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    print(
        "| task | commanded / episode | discovered / episode | commanded found within "
        f"{MATCH_FRAMES} frames | offset median (max) | extra / episode |"
    )
    print("|---|---|---|---|---|---|")
    for task in sorted(EXPERTS):
        env = BimanualEnv(task, record=True)
        expert = make_expert(env)
        commanded_n, found_n, offsets, matched, extra = [], [], [], 0, []
        for seed in range(args.episodes):
            trajectory = rollout(env, expert, seed).trajectory
            commanded = trajectory["keyframe_ends"]
            found = discover_keyframes(
                trajectory["joint_vel"], trajectory["joint_pos"], trajectory["gripper_command"]
            )
            distance = found[None, :] - commanded[:, None]
            nearest = distance[np.arange(len(commanded)), np.abs(distance).argmin(axis=1)]
            offsets += nearest.tolist()
            matched += int((np.abs(nearest) <= MATCH_FRAMES).sum())
            extra.append(int((np.abs(distance).min(axis=0) > MATCH_FRAMES).sum()))
            commanded_n.append(len(commanded))
            found_n.append(len(found))
        offsets = np.abs(offsets)
        print(
            f"| {task} | {np.mean(commanded_n):.1f} | {np.mean(found_n):.1f} | "
            f"{matched / sum(commanded_n):.0%} | {np.median(offsets):.0f} ({offsets.max()}) | "
            f"{np.mean(extra):.2f} |"
        )


if __name__ == "__main__":
    main()
