"""Evaluating a policy on seeded episodes: success with a confidence interval, failure modes,
and a few rollouts as video.

- `kstar_rl.evaluation.report`: `EpisodeResult`, `EvaluationReport`, `wilson_interval`,
  `mean_gap_interval`, `EVAL_SEED_OFFSET`;
- `kstar_rl.evaluation.local`: the episodes through a TorchRL collector on this machine
  (`policy_env`, `make_collector`, `FailSafeActor`);
- `kstar_rl.evaluation.ray_backend`: the seeds sharded over a Ray cluster;
- `kstar_rl.evaluation.settings`: `EvalSettings`, every setting of an evaluation, checked;
- `kstar_rl.evaluation.backends`: `evaluate(backend=...)` on top of both.
"""

from kstar_rl.evaluation.backends import evaluate
from kstar_rl.evaluation.local import FailSafeActor, make_collector, policy_env
from kstar_rl.evaluation.report import (
    EVAL_SEED_OFFSET,
    EpisodeResult,
    EvaluationReport,
    mean_gap_interval,
    wilson_interval,
)
from kstar_rl.evaluation.settings import BACKENDS, COLLECTORS, EvalSettings

__all__ = [
    "BACKENDS",
    "COLLECTORS",
    "EVAL_SEED_OFFSET",
    "EpisodeResult",
    "EvalSettings",
    "EvaluationReport",
    "FailSafeActor",
    "evaluate",
    "make_collector",
    "mean_gap_interval",
    "policy_env",
    "wilson_interval",
]
