"""Collect scripted-expert demonstrations into Zarr stores, one per task.

    python recipes/collect_demos.py --tasks lift_ball push_box --episodes 100 --workers 2

Each task goes to ``<out>/<task>.zarr``. Rerunning the same command after an interruption
resumes: committed episodes stay, and collection goes on from the next seed. Only successful
episodes are kept; the failed seeds and their reasons are printed and kept in the store.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs.experts import EXPERTS


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=sorted(EXPERTS), choices=sorted(EXPERTS))
    parser.add_argument("--episodes", type=int, default=100, help="successful episodes per task")
    parser.add_argument("--out", type=Path, default=Path("data/demos"))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--cameras", nargs="*", default=[], help="e.g. front overhead")
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--depth", action="store_true")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)

    args.out.mkdir(parents=True, exist_ok=True)
    for task in args.tasks:
        config = CollectionConfig(
            task=task,
            episodes=args.episodes,
            first_seed=args.first_seed,
            workers=args.workers,
            cameras=tuple(args.cameras),
            image_size=args.image_size,
            depth=args.depth,
        )
        store = args.out / f"{task}.zarr"
        with tqdm(total=args.episodes, desc=task, disable=args.quiet, unit="ep") as bar:

            def progress(committed: int, failed: int, bar=bar) -> None:
                bar.n = committed
                bar.set_postfix(failed=failed)
                bar.refresh()

            report = collect(str(store), config, progress)
        print(
            f"{task}: {report.committed} episodes in {store} ({report.added} added, "
            f"{len(report.failed)} failed, {report.seconds:.1f} s)"
        )
        for seed, reason in sorted(report.failed.items()):
            print(f"  seed {seed}: {reason}")


if __name__ == "__main__":
    main()
