"""What an evaluation worker pays to import, by package (docs/performance.md).

    python bench/imports.py [--runs 5] [--before CHECKOUT]

Each run is a fresh interpreter under ``python -X importtime``: ``import kstar_rl.evaluation``
(what every spawned or Ray worker imports), and the same followed by what a low-dim worker then
loads to evaluate (a KStar model built and sampled once). Runs alternate with the floor,
``import torch, tensordict, torchrl`` (what any TorchRL worker pays), so a slow spell of a
shared machine hits each alike. With ``--before``, the same runs on another checkout of the
library (its folder on ``PYTHONPATH``), interleaved: the before/after of an import change.

Prints the median wall time of each with which heavy modules it imported (none of them is
called by a low-dim evaluation), and the median self time per top-level package of the
worker's imports (the packages behind the total).
"""

from __future__ import annotations

import argparse
import collections
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

FLOOR = "import torch, tensordict, torchrl"
EVALUATION = "import kstar_rl.evaluation"
WORKER = (
    "import kstar_rl.evaluation\n"
    "from kstar_rl.modules import KStarConfig, KStarDiffuser\n"
    "from kstar_rl.modules.example_batch import policy_batch\n"
    "KStarDiffuser(KStarConfig.cpu()).eval().sample(policy_batch(batch=1)['observation'], 2)\n"
)


HEAVY = ("transformers", "matplotlib", "scipy.stats", "diffusers.pipelines")
REPORT = f"\nimport sys; print(sorted(m for m in {HEAVY!r} if m in sys.modules))"


def timed_run(code: str, checkout: Path | None) -> tuple[float, dict[str, float], str]:
    """(wall seconds, {top-level package: self seconds}, which of `HEAVY` it imported) of one
    fresh interpreter importing ``checkout``'s library (None: this one's)."""
    env = dict(os.environ)
    root = checkout or Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = str(root)  # and the interpreter starts there: `-c` puts its cwd first
    start = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code + REPORT],
        capture_output=True, text=True, env=env, check=True, cwd=root,
    )  # fmt: skip
    wall = time.perf_counter() - start
    packages: dict[str, float] = collections.defaultdict(float)
    for line in done.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _, name = line.removeprefix("import time:").split("|")
        packages[name.strip().split(".")[0]] += int(self_us) / 1e6
    return wall, packages, done.stdout.strip()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--before", type=Path, default=None, help="another checkout to compare")
    args = parser.parse_args()
    checkouts = {"this checkout": None}
    if args.before is not None:
        checkouts = {"before": args.before.resolve(), "this checkout": None}
    rows = [("floor: " + FLOOR, FLOOR, None)]
    for label, checkout in checkouts.items():
        rows += [(f"{EVALUATION} ({label})", EVALUATION, checkout),
                 (f"low-dim worker ({label})", WORKER, checkout)]  # fmt: skip
    walls: dict[str, list[float]] = collections.defaultdict(list)
    heavy: dict[str, str] = {}
    packages: dict[str, dict[str, list[float]]] = {}
    for _ in range(args.runs):
        for label, code, checkout in rows:
            wall, by_package, heavy[label] = timed_run(code, checkout)
            walls[label].append(wall)
            table = packages.setdefault(label, collections.defaultdict(list))
            for name, seconds in by_package.items():
                table[name].append(seconds)
    print(
        f"| interpreter importing | median s | min - max s ({args.runs} runs) | of {HEAVY} |\n"
        "|---|---|---|---|"
    )
    for label, *_ in rows:
        times = walls[label]
        print(
            f"| {label} | {statistics.median(times):.2f} | {min(times):.2f} - {max(times):.2f} | "
            f"{heavy[label]} |"
        )
    worker = packages["low-dim worker (this checkout)"]
    medians = {
        name: statistics.median(v + [0.0] * (args.runs - len(v))) for name, v in worker.items()
    }
    print("\n| package (low-dim worker, this checkout) | median self s |\n|---|---|")
    for name, seconds in sorted(medians.items(), key=lambda kv: -kv[1])[:15]:
        print(f"| {name} | {seconds:.2f} |")


if __name__ == "__main__":
    main()
