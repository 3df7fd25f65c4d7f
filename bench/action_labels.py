"""Commanded against reached TCP positions at the demonstrations' keyframes, per task.

    python bench/action_labels.py [--stores data/demos] [--episodes 30]

Reads ``<stores>/<task>_100.zarr`` (made by recipes/reproduce.py or collect_demos.py). For each
target keyframe: the distance between the command the training label uses (the stored action
`COMMAND_LAG` frames before it) and the TCP position reached there, the larger of the two arms.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from kstar_rl.data import ZarrStorage
from kstar_rl.data.windows import COMMAND_LAG

TASKS = ("lift_ball", "push_box", "pick_laptop", "handover_item_easy", "sweep_dustpan")


def gaps(store: Path, episodes: int) -> np.ndarray:
    storage = ZarrStorage(store, cache=True)
    out = []
    for episode in range(min(episodes, storage.n_episodes)):
        start, end = storage.episode_bounds(episode)
        frames = storage.get(slice(start, end))
        command, reached = frames["action"].numpy(), frames["tcp_pose"].numpy()
        for f in storage.keyframes(episode) - start:
            if f == 0:
                continue
            sent = command[max(f - COMMAND_LAG, 0)].reshape(2, 8)[:, :3]
            out.append(np.linalg.norm(sent - reached[f, :, :3], axis=1).max())
    return np.array(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stores", type=Path, default=Path("data/demos"))
    parser.add_argument("--episodes", type=int, default=30)
    args = parser.parse_args()
    print("| task | keyframes | median (cm) | p90 (cm) | farther than 2 cm |")
    print("|---|---|---|---|---|")
    for task in TASKS:
        store = args.stores / f"{task}_100.zarr"
        if not store.exists():
            print(f"| {task} | no store at {store} | | | |")
            continue
        d = gaps(store, args.episodes) * 100
        print(
            f"| {task} | {len(d)} | {np.median(d):.1f} | {np.percentile(d, 90):.1f} "
            f"| {np.mean(d > 2):.0%} |"
        )


if __name__ == "__main__":
    main()
