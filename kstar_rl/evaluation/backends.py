"""`evaluate`: a policy on seeded episodes, on this machine or sharded over Ray.

The same arguments and the same per-episode results either way (`kstar_rl.evaluation.local`,
`kstar_rl.evaluation.ray_backend`); the settings (`EvalSettings`) and the call's own values
are checked in the calling process, before any worker starts.
"""

from __future__ import annotations

from kstar_rl.evaluation.local import check_arguments, evaluate_locally
from kstar_rl.evaluation.ray_backend import evaluate_on_ray
from kstar_rl.evaluation.report import EvaluationReport
from kstar_rl.evaluation.settings import EvalSettings
from kstar_rl.modules import KStarDiffuser


def evaluate(
    model: KStarDiffuser,
    task: str,
    episodes: int,
    settings: EvalSettings | None = None,
    progress=None,
    **changes,
) -> EvaluationReport:
    """Roll the policy out on seeds ``first_seed .. first_seed + episodes - 1`` of ``task``
    through a TorchRL collector over ``workers`` envs (see `make_collector`), as ``settings``
    say (`EvalSettings`; keyword ``changes`` replace its fields, e.g. ``workers=2``).
    ``steps`` and ``sampler`` override the model's sampling configuration; ``task_options``
    go to the task's constructor (`make_task`). ``ik_posture``: the controller's IK is seeded
    and softly pulled toward the joint head's predicted angles (`IKPostureInAction`; no effect
    for a policy without the kinematic module). ``n_execute``: keyframes of each predicted
    chunk executed before sampling again (`KStarActor`; 1 replans at every keyframe);
    ``ensemble=k``: ACT's temporal ensembling of the overlapping chunks (`KStarActor`).
    ``backend="ray"`` shards the seeds over ``workers`` Ray tasks on the cluster at
    ``address`` (`kstar_rl.evaluation.ray_backend`; the same per-episode results; a dead
    worker's shard is run again). ``progress(done, total)`` is called as episodes end.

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
    s = (settings or EvalSettings()).replace(**changes)
    check_arguments(task, episodes, s.task_options)
    if s.backend == "ray":
        return evaluate_on_ray(
            model, task, episodes, s.first_seed, s.workers, s.video_episodes, s.out_dir,
            s.address, progress, steps=s.steps, collector=s.collector, sampler=s.sampler,
            task_options=s.task_options, ik_posture=s.ik_posture, n_execute=s.n_execute,
            ensemble=s.ensemble,
        )  # fmt: skip
    return evaluate_locally(
        model, task, episodes, s.first_seed, s.steps, s.video_episodes, s.out_dir, progress,
        s.workers, s.collector, s.sampler, s.task_options, s.ik_posture, s.device, s.n_execute,
        s.ensemble,
    )  # fmt: skip
