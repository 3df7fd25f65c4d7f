"""`evaluate`: a policy on seeded episodes, on this machine or sharded over Ray.

The same arguments and the same per-episode results either way (`kstar_rl.evaluation.local`,
`kstar_rl.evaluation.ray_backend`); settings are checked here, in the calling process, before
any worker starts.
"""

from __future__ import annotations

from pathlib import Path

import torch

from kstar_rl.evaluation.local import check_arguments, evaluate_locally
from kstar_rl.evaluation.ray_backend import evaluate_on_ray
from kstar_rl.evaluation.report import EVAL_SEED_OFFSET, EvaluationReport
from kstar_rl.modules import KStarDiffuser

BACKENDS = ("local", "ray")


def evaluate(
    model: KStarDiffuser,
    task: str,
    episodes: int,
    first_seed: int = EVAL_SEED_OFFSET,
    steps: int | None = None,
    video_episodes: int = 2,
    out_dir: str | Path | None = None,
    progress=None,
    workers: int = 1,
    collector: str = "sync",
    sampler: str | None = None,
    task_options: dict | None = None,
    ik_posture: bool = False,
    device: str | torch.device | None = None,
    n_execute: int = 1,
    ensemble: float | None = None,
    backend: str = "local",
    address: str | None = None,
) -> EvaluationReport:
    """Roll the policy out on seeds ``first_seed .. first_seed + episodes - 1`` of ``task``
    through a TorchRL collector over ``workers`` envs (see `make_collector`). ``steps`` and
    ``sampler`` ("ddpm" or "ddim") override the model's sampling configuration;
    ``task_options`` go to the task's constructor (`make_task`). ``ik_posture``: the
    controller's IK is seeded and softly pulled toward the joint head's predicted angles
    (`IKPostureInAction`; no effect for a policy without the kinematic module).
    ``n_execute``: keyframes of each predicted chunk executed before sampling again
    (`KStarActor`; 1 replans at every keyframe); ``ensemble=k``: ACT's temporal ensembling of
    the overlapping chunks (`KStarActor`). ``backend="ray"`` shards the seeds over ``workers``
    Ray tasks on the cluster at ``address`` (`kstar_rl.evaluation.ray_backend`; the same per-episode
    results; a dead worker's shard is run again).

    The envs render what the policy observes (``model.config.observation``: its cameras, at
    its image size and modalities) and, with language on, carry the feature of ``task``'s
    instruction (from the model's instruction cache: no text model is needed for an
    instruction the checkpoint was trained with). ``device`` moves the policy there
    ("auto", "cpu", "cuda:N"; default: where it is); the envs step on the CPU.

    Worker ``w`` takes seeds ``first_seed + w``, ``+ workers``, ...; episodes past the wanted
    seeds are dropped. The first ``video_episodes`` seeds are filmed as GIFs in ``out_dir``
    (none without it). With deterministic sampling every row draws its own seeded noise
    (`KStarActor`), so the actions, and the result, do not depend on the worker count (up to
    float rounding in batched layers).
    """
    check_arguments(task, episodes, workers, collector, sampler, task_options)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    task_options = dict(task_options or {})
    if backend == "ray":
        return evaluate_on_ray(
            model, task, episodes, first_seed, workers, video_episodes, out_dir, address,
            progress, steps=steps, collector=collector, sampler=sampler,
            task_options=task_options, ik_posture=ik_posture, n_execute=n_execute,
            ensemble=ensemble,
        )  # fmt: skip
    return evaluate_locally(
        model, task, episodes, first_seed, steps, video_episodes, out_dir, progress, workers,
        collector, sampler, task_options, ik_posture, device, n_execute, ensemble,
    )  # fmt: skip
