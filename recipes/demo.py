"""The main job on one task, end to end: collect demonstrations, train, evaluate.

    make demo            # = python recipes/demo.py
    python recipes/demo.py --demos 20 --steps 3000 --episodes 20 --out outputs/demo

1. Collects ``--demos`` lift_ball demonstrations with the scripted expert into
   ``<out>/demos/lift_ball.zarr`` (2 workers; kept and resumed on a rerun).
2. Trains KStar Diffuser's CPU preset (`KStarConfig.cpu()`, low-dim observations) for
   ``--steps`` steps from the replay buffer (``<out>/train``; rerunning resumes from latest.pt).
3. Evaluates the EMA policy on ``--episodes`` seeded episodes disjoint from the demonstrations,
   prints the success table, and writes the results JSON, videos of two rollouts (mp4) and the loss
   curve (PNG).
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from kstar_rl.checkpoints import load_policy
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.training import TrainSettings, train

TASK = "lift_ball"


def loss_plot(losses: list[tuple[int, float]], path: Path) -> None:
    steps, values = np.array(losses).T
    window = max(1, len(values) // 50)
    smooth = np.convolve(values, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, values, alpha=0.3, label="loss")
    ax.plot(steps[window - 1 :], smooth, label=f"mean of {window}")
    ax.set(
        xlabel="training step",
        ylabel="loss_diffusion + loss_kinematic",
        yscale="log",
        title=f"KStar Diffuser (CPU preset), {TASK}",
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("outputs/demo"))
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    started = time.perf_counter()

    store = args.out / "demos" / f"{TASK}.zarr"
    store.parent.mkdir(parents=True, exist_ok=True)
    collected = collect(str(store), CollectionConfig(TASK, args.demos, workers=args.workers))
    print(
        f"[1/3] {collected.committed} {TASK} demonstrations in {store} "
        f"({collected.added} new, {len(collected.failed)} failed, {collected.seconds:.0f} s)"
    )

    settings = TrainSettings(
        store=str(store),
        out_dir=str(args.out / "train"),
        steps=args.steps,
        warmup_steps=min(500, args.steps // 10),
        checkpoint_every=500,
        resume="latest",
        progress=not args.quiet,
    )
    result = train(settings)
    plot = args.out / "loss.png"
    loss_plot(result["losses"], plot)
    print(
        f"[2/3] trained {args.steps} steps ({result['seconds']:.0f} s this run): "
        f"{result['checkpoint']}"
    )

    report = evaluate(
        load_policy(result["checkpoint"]),
        TASK,
        args.episodes,
        video_episodes=2,
        out_dir=args.out / "evaluate",
    )
    print(f"[3/3] evaluated {args.episodes} episodes in {report.seconds:.0f} s\n")
    print(report.table())
    print(f"\nresults: {args.out / 'evaluate' / f'{TASK}_evaluation.json'}")
    print(f"video:   {report.video}")
    print(f"plot:    {plot}")
    print(f"total:   {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
