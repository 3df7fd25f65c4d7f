"""What an evaluation reports: each episode's outcome, the success rate with its Wilson
interval, failure modes, and the bootstrap interval of a gap between two policies.
Evaluation seeds start at ``EVAL_SEED_OFFSET``, far from the demonstration seeds (0, 1, ...).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

EVAL_SEED_OFFSET = 100_000


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_gap_interval(
    first: Sequence[Sequence[Sequence[bool]]],
    second: Sequence[Sequence[Sequence[bool]]],
    draws: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Mean over tasks of ``first``'s success minus ``second``'s, with a 95% interval.

    Each argument holds, per task, per training seed, the episodes' outcomes. The interval is
    a two-level bootstrap: training seeds are resampled, then each drawn seed's episodes, so
    that it carries both the spread between training runs and the evaluation's own noise (a
    Wilson interval per cell only has the latter).
    """
    if len(first) != len(second) or not first:
        raise ValueError(
            f"first and second need outcomes for the same tasks, got {len(first)} and "
            f"{len(second)} tasks"
        )
    rng = np.random.default_rng(seed)

    def draw(seeds: Sequence[Sequence[bool]]) -> np.ndarray:
        """[draws] bootstrap means of one policy on one task."""
        if not seeds or not all(len(s) for s in seeds):
            raise ValueError("every task needs at least one seed with at least one episode")
        runs = [np.asarray(s, dtype=float) for s in seeds]
        picked = rng.integers(len(runs), size=(draws, len(runs)))
        means = np.zeros(draws)
        for slot in range(len(runs)):  # each drawn seed gets its own resample of episodes
            for k, outcomes in enumerate(runs):
                rows = np.flatnonzero(picked[:, slot] == k)
                episodes = rng.integers(len(outcomes), size=(len(rows), len(outcomes)))
                means[rows] += outcomes[episodes].mean(1)
        return means / len(runs)

    def observed(seeds: Sequence[Sequence[bool]]) -> float:
        return float(np.mean([np.mean(s) for s in seeds]))

    gaps = np.mean([draw(a) - draw(b) for a, b in zip(first, second, strict=True)], axis=0)
    gap = float(np.mean([observed(a) - observed(b) for a, b in zip(first, second, strict=True)]))
    low, high = np.quantile(gaps, [0.025, 0.975])
    return gap, float(low), float(high)


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    keyframe_steps: int
    ik_failure: bool
    self_collision: bool
    error: str = ""
    stage: int = -1  # the highest task stage reached, where the env reports one (gym-aloha)


@dataclass
class EvaluationReport:
    task: str
    episodes: list[EpisodeResult] = field(default_factory=list)
    seconds: float = 0.0
    video: str | None = None

    @property
    def success_rate(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else 0.0

    def summary(self) -> dict:
        n = len(self.episodes)
        successes = sum(e.success for e in self.episodes)
        low, high = wilson_interval(successes, n)
        return {
            "task": self.task,
            "episodes": n,
            "success_rate": successes / max(n, 1),
            "success_ci95": [low, high],
            "ik_failure_rate": float(np.mean([e.ik_failure for e in self.episodes])) if n else 0.0,
            "self_collision_rate": float(np.mean([e.self_collision for e in self.episodes]))
            if n
            else 0.0,
            "mean_keyframe_steps": float(np.mean([e.keyframe_steps for e in self.episodes]))
            if n
            else 0.0,
            "errors": sum(bool(e.error) for e in self.episodes),
            # where failures stopped, on staged benchmarks: stage -> episodes that reached it last
            "stages": dict(sorted(Counter(e.stage for e in self.episodes if e.stage >= 0).items())),
            "seconds": self.seconds,
            "video": self.video,
        }

    def table(self) -> str:
        s = self.summary()
        low, high = s["success_ci95"]
        return (
            "| task | episodes | success | 95% CI | IK failure | self-collision | keyframes "
            "| errors |\n|---|---|---|---|---|---|---|---|\n"
            f"| {s['task']} | {s['episodes']} | {s['success_rate']:.0%} | {low:.0%}–{high:.0%} | "
            f"{s['ik_failure_rate']:.0%} | {s['self_collision_rate']:.0%} | "
            f"{s['mean_keyframe_steps']:.1f} | {s['errors']} |"
        )

    def write_json(self, path: Path) -> None:
        data = {"summary": self.summary(), "episodes": [asdict(e) for e in self.episodes]}
        path.write_text(json.dumps(data, indent=1))

    @classmethod
    def read_json(cls, path: str | Path) -> EvaluationReport:
        """A report `write_json` wrote (an evaluation's ``<task>_evaluation.json``)."""
        data = json.loads(Path(path).read_text())
        summary = data["summary"]
        episodes = [EpisodeResult(**episode) for episode in data["episodes"]]
        return cls(summary["task"], episodes, summary["seconds"], summary["video"])
