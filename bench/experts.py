"""Scripted-expert success per task over seeded episodes (the table of docs/tasks.md).

    python bench/experts.py [--episodes 100] [--tasks lift_ball push_box] [--workers 2]
    python bench/experts.py --first-seed 20000   # a range kept back from development

Seeds first_seed..first_seed+N-1 (default 0: the demonstration seeds). An episode that raises
counts as a failure and its error is printed; the run goes on.
"""

from __future__ import annotations

import argparse
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from kstar_rl.envs import TASKS
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.registration import make_gym_env


def run_task(task: str, seeds: list[int]) -> list[dict]:
    env = make_gym_env(task)
    expert = make_expert(env)
    rows = []
    for seed in seeds:
        start = time.perf_counter()
        try:
            episode = rollout(env, expert, seed)
            infos = episode.infos
            rows.append(
                {
                    "seed": seed,
                    "success": episode.success,
                    "steps": episode.keyframe_steps,
                    "ik_failure": any(bool(i["ik_failure"].any()) for i in infos),
                    "self_collision": any(bool(i["self_collision"]) for i in infos),
                    "seconds": time.perf_counter() - start,
                    "sim_seconds": float(env.data.time),
                    "error": None,
                }
            )
        except Exception as err:  # a failed episode is recorded, the run goes on
            rows.append({"seed": seed, "success": False, "error": repr(err), "seconds": 0.0})
            traceback.print_exc()
    env.close()
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--first-seed", type=int, default=0)
    args = parser.parse_args()
    first, last = args.first_seed, args.first_seed + args.episodes
    jobs = [
        (task, list(range(first + w, last, args.workers)))
        for task in args.tasks
        for w in range(args.workers)
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_task, *zip(*jobs, strict=True)))
    by_task: dict[str, list[dict]] = {t: [] for t in args.tasks}
    for (task, _), rows in zip(jobs, results, strict=True):
        by_task[task] += rows
    print(f"\n{args.episodes} seeded episodes per task (seeds {first}..{last - 1})\n")
    print(
        "| task | success | 95% CI | keyframes (mean) | episodes with IK failure | "
        "with arm-arm contact | sim s / episode | wall s / episode | errors |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for task, rows in by_task.items():
        ok = [r for r in rows if r["error"] is None]
        n, p = len(rows), np.mean([r["success"] for r in rows])
        half = 1.96 * np.sqrt(p * (1 - p) / n) if n else 0.0
        failed = sorted(r["seed"] for r in rows if not r["success"])
        print(
            f"| {task} | {p:.0%} | ±{half:.0%} | {np.mean([r['steps'] for r in ok]):.1f} | "
            f"{np.mean([r['ik_failure'] for r in ok]):.0%} | "
            f"{np.mean([r['self_collision'] for r in ok]):.0%} | "
            f"{np.mean([r['sim_seconds'] for r in ok]):.1f} | "
            f"{np.mean([r['seconds'] for r in ok]):.2f} | {n - len(ok)} |"
        )
        if failed:
            print(f"|   failed seeds: {failed[:30]}{' ...' if len(failed) > 30 else ''} |")


if __name__ == "__main__":
    main()
