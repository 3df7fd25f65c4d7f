"""Evaluating a policy on seeded episodes: success with a confidence interval, failure modes,
and a few rollouts as a GIF.

Episodes run through a TorchRL collector (`Collector` over a `ParallelEnv` of workers, or
`MultiSyncCollector`): each worker's env is the task's TorchRL env with `KeyframeHistory`, and
gymnasium wrappers in the worker give every episode its seed, turn an exception into a recorded
failure and film the first episodes. Evaluation seeds start at ``EVAL_SEED_OFFSET``, far from
the demonstration seeds (0, 1, ...).
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import InitTracker, ParallelEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType

from kstar_rl.devices import resolve_device
from kstar_rl.envs import make_env
from kstar_rl.envs.episode_wrappers import EpisodeErrors, FilmEpisodes, SeedSchedule
from kstar_rl.envs.ik_posture import IKPostureInAction
from kstar_rl.envs.tasks import check_task_options, make_task
from kstar_rl.keys import (
    ACTION,
    DENSE_OBSERVATION_KEYS,
    EPISODE_ERROR,
    EPISODE_SEED,
    IK_FAILURE,
    OBSERVATION,
    SELF_COLLISION,
    SUCCESS,
    TASK_STAGE,
)
from kstar_rl.modules import KStarActor, KStarDiffuser
from kstar_rl.modules.config import SAMPLERS
from kstar_rl.observation import PolicyObservation
from kstar_rl.transforms import InstructionFeatures, KeyframeHistory, frame_ranks_from_spec

EVAL_SEED_OFFSET = 100_000
COLLECTORS = ("sync", "multisync")
BACKENDS = ("local", "ray")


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


def policy_env(
    task: str,
    history: int,
    render: bool = False,
    wrappers: Sequence[Callable[[gym.Env], gym.Env]] = (),
    observation: PolicyObservation | None = None,
    instruction_features: torch.Tensor | None = None,
    **env_kwargs,
) -> TransformedEnv:
    """The task's TorchRL env with the keyframe history the policy reads (``env_kwargs`` go to
    `BimanualEnv`, e.g. ``max_episode_steps``).

    ``observation`` (a policy's `PolicyObservation`) picks the cameras the env renders, at the
    policy's size and modalities, and the keys given a history; without it, every low-dim key
    and no camera. ``instruction_features`` ``[D]`` are written to every step's
    ``("observation", "text_features")`` (`InstructionFeatures`)."""
    render_mode = "rgb_array" if render else None
    if observation is not None:
        env_kwargs.setdefault("cameras", observation.camera_config())
    env = make_env(task, render_mode=render_mode, wrappers=wrappers, **env_kwargs)
    keys = (
        [(OBSERVATION, k) for k in DENSE_OBSERVATION_KEYS]
        if observation is None
        else observation.nested_keys(instruction=False)
    )
    env.append_transform(
        KeyframeHistory(history, frame_ranks_from_spec(env.observation_spec, keys))
    )
    if instruction_features is not None:
        env.append_transform(InstructionFeatures(instruction_features))
    return env


def _worker_env(
    task: str,
    history: int,
    seeds: list[int],
    film: list[int],
    out_dir: str,
    log: str,
    task_options: dict | None = None,
    ik_posture: bool = False,
    observation: PolicyObservation | None = None,
    instruction_features: torch.Tensor | None = None,
) -> TransformedEnv:
    """One evaluation worker's env: what the policy observes (its cameras and instruction),
    its share of the seeds, errors caught, some episodes filmed (and with ``ik_posture`` an
    action that carries the IK posture: `IKPostureInAction`).

    Module level (and called through `functools.partial`) so that worker processes can pickle it.
    """
    wrappers = [IKPostureInAction] if ik_posture else []
    wrappers += [partial(SeedSchedule, seeds=seeds), partial(EpisodeErrors, log=log)]
    if film:
        wrappers.append(partial(FilmEpisodes, seeds=film, out_dir=out_dir, prefix=task))
    env = policy_env(
        task,
        history,
        render=bool(film),
        wrappers=wrappers,
        observation=observation,
        instruction_features=instruction_features,
        task_options=task_options,
    )
    env.append_transform(InitTracker())  # marks episode starts for a chunk-executing actor
    return env


class FailSafeActor(TensorDictModuleBase):
    """The actor, but a call that raises logs the error against each row's episode seed (one
    JSON line each, like `EpisodeErrors`) and returns NaN actions, which end those episodes as
    failures in the envs instead of stopping the collector."""

    def __init__(self, actor: KStarActor, log: str | Path):
        super().__init__()
        self.actor = actor
        self.log = str(log)
        self.in_keys, self.out_keys = actor.in_keys, actor.out_keys
        self.action_dim = actor.action_dim

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        try:
            return self.actor(tensordict)
        except Exception as error:
            seeds = tensordict.get(EPISODE_SEED, None)
            seeds = [-1] if seeds is None else seeds.reshape(-1).tolist()
            with open(self.log, "a") as f:
                for seed in seeds:
                    record = {
                        "seed": int(seed),
                        "error": f"policy raised {type(error).__name__}: {error}",
                        "traceback": traceback.format_exc(limit=4),
                    }
                    f.write(json.dumps(record) + "\n")
            nan = torch.full((*tensordict.batch_size, self.action_dim), float("nan"))
            tensordict.set(ACTION, nan)
            return tensordict


def make_collector(
    actor: KStarActor,
    env_fns: list[Callable[[], TransformedEnv]],
    kind: str = "sync",
    frames_per_worker: int = 5,
):
    """A TorchRL collector over the workers' envs: ``"sync"`` steps them in a `ParallelEnv` with
    the policy in this process; ``"multisync"`` runs one `Collector` per worker process, each
    with its own copy of the policy (`MultiSyncCollector`)."""
    common = dict(
        total_frames=-1,
        exploration_type=ExplorationType.DETERMINISTIC,
        split_trajs=False,
        trust_policy=True,
        auto_register_policy_transforms=False,
    )
    if kind == "sync":
        env = env_fns[0]() if len(env_fns) == 1 else ParallelEnv(len(env_fns), env_fns)
        return Collector(env, actor, frames_per_batch=frames_per_worker * len(env_fns), **common)
    if kind == "multisync":
        return MultiSyncCollector(
            env_fns, actor, frames_per_batch=frames_per_worker * len(env_fns), **common
        )
    raise ValueError(f"collector must be one of {COLLECTORS}, got {kind!r}")


class _EpisodeLedger:
    """Per-trajectory accumulation of collected steps into finished `EpisodeResult` s."""

    def __init__(self, wanted: set[int]):
        self.wanted = wanted
        self.open: dict[int, dict] = {}
        self.done: dict[int, EpisodeResult] = {}

    def add(self, batch: TensorDictBase) -> None:
        batch = batch.reshape(-1)
        nxt = batch["next"]
        traj = batch["collector", "traj_ids"].tolist()
        seeds = nxt[EPISODE_SEED].tolist()
        done = nxt["done"].reshape(-1).tolist()
        success = nxt[SUCCESS].reshape(-1).tolist()
        error = nxt[EPISODE_ERROR].reshape(-1).tolist()
        ik = nxt[IK_FAILURE].reshape(len(batch), -1).any(-1).tolist()
        collision = nxt[SELF_COLLISION].reshape(-1).tolist()
        stages = nxt[TASK_STAGE].reshape(-1).tolist() if TASK_STAGE in nxt.keys() else None
        for i, t in enumerate(traj):
            e = self.open.setdefault(t, {"steps": 0, "ik": False, "collision": False})
            e["steps"] += 1
            e["ik"] |= ik[i]
            e["collision"] |= collision[i]
            if done[i]:
                del self.open[t]
                seed = seeds[i]
                if seed in self.wanted and seed not in self.done:
                    self.done[seed] = EpisodeResult(
                        seed=seed,
                        success=bool(success[i]) and not error[i],
                        keyframe_steps=e["steps"],
                        ik_failure=e["ik"],
                        self_collision=e["collision"],
                        error="raised (see errors)" if error[i] else "",
                        stage=int(stages[i]) if stages is not None else -1,
                    )

    @property
    def finished(self) -> bool:
        return len(self.done) == len(self.wanted)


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
    Ray tasks on the cluster at ``address`` (`kstar_rl.ray_evaluation`; the same per-episode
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
    _check_arguments(task, episodes, workers, collector, sampler, task_options)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    task_options = dict(task_options or {})
    if backend == "ray":
        from kstar_rl.ray_evaluation import evaluate_on_ray

        return evaluate_on_ray(
            model, task, episodes, first_seed, workers, video_episodes, out_dir, address,
            progress, steps=steps, collector=collector, sampler=sampler,
            task_options=task_options, ik_posture=ik_posture, n_execute=n_execute,
            ensemble=ensemble,
        )  # fmt: skip
    if device is not None:
        model = model.to(resolve_device(device))
    started = time.perf_counter()
    workers = min(workers, episodes)
    wanted = list(range(first_seed, first_seed + episodes))
    filmed = wanted[:video_episodes] if out_dir is not None else []
    scratch = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="kstar_eval"))
    scratch.mkdir(parents=True, exist_ok=True)
    log = scratch / f"{task}_errors.jsonl"
    log.unlink(missing_ok=True)
    env_fns = _worker_env_fns(
        model, task, wanted, filmed, workers, scratch, log, task_options, ik_posture
    )
    policy = KStarActor(
        model.eval(),
        steps=steps,
        sampler=sampler,
        posture_in_action=ik_posture,
        n_execute=n_execute,
        ensemble=ensemble,
    )
    ledger = _EpisodeLedger(set(wanted))
    _collect_until_done(
        make_collector(FailSafeActor(policy, log), env_fns, collector), ledger, progress
    )
    errors = _read_errors(log)
    if out_dir is None:  # the scratch folder only carried the workers' error log
        shutil.rmtree(scratch, ignore_errors=True)
    report = EvaluationReport(task)
    for seed in wanted:
        result = ledger.done[seed]
        if seed in errors:
            result.error = errors[seed]
        report.episodes.append(result)
    report.seconds = time.perf_counter() - started
    if out_dir is not None:
        videos = [scratch / f"{task}_seed{s}.{ext}" for s in filmed for ext in ("mp4", "gif")]
        report.video = ", ".join(str(v) for v in videos if v.exists()) or None
        report.write_json(scratch / f"{task}_evaluation.json")
    return report


def _check_arguments(
    task: str,
    episodes: int,
    workers: int,
    collector: str,
    sampler: str | None,
    task_options: dict | None,
) -> None:
    """Refuse bad settings in the calling process, before any worker starts."""
    if episodes < 1 or workers < 1:
        raise ValueError(f"episodes and workers must be >= 1, got {episodes}, {workers}")
    if collector not in COLLECTORS:
        raise ValueError(f"collector must be one of {COLLECTORS}, got {collector!r}")
    if sampler is not None and sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {sorted(SAMPLERS)} or None, got {sampler!r}")
    check_task_options(task, dict(task_options or {}))  # a bad option fails here, not in a worker


def _worker_env_fns(
    model: KStarDiffuser,
    task: str,
    wanted: list[int],
    filmed: list[int],
    workers: int,
    scratch: Path,
    log: Path,
    task_options: dict,
    ik_posture: bool,
) -> list:
    """One picklable env factory per worker; worker ``w`` takes every ``workers``-th seed from
    the ``w``-th, and renders what the model observes (with its instruction's feature)."""
    observation = model.config.observation
    features = None
    if observation.instruction:
        features = model.instruction_feature(make_task(task).instruction).detach().cpu()
    fns = []
    for w in range(workers):
        seeds = wanted[w::workers]
        fns.append(
            partial(
                _worker_env,
                task,
                model.config.history,
                seeds,
                [s for s in filmed if s in seeds],
                str(scratch),
                str(log),
                task_options,
                ik_posture,
                observation,
                features,
            )
        )
    return fns


def _collect_until_done(runner, ledger: _EpisodeLedger, progress) -> None:
    """Feed the collector's batches to the ledger until every wanted seed has finished."""
    try:
        with torch.inference_mode():
            for batch in runner:
                ledger.add(batch)
                if progress:
                    progress(len(ledger.done), len(ledger.wanted))
                if ledger.finished:
                    break
    finally:
        runner.shutdown()


def _read_errors(log: Path) -> dict[int, str]:
    if not log.exists():
        return {}
    errors = {}
    for line in log.read_text().splitlines():
        record = json.loads(line)  # the first error of an episode is its cause
        errors.setdefault(record["seed"], f"{record['error']}\n{record['traceback']}")
    return errors
