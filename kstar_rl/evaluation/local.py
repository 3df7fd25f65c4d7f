"""Evaluation on this machine: seeded episodes through a TorchRL collector (`Collector` over a
`ParallelEnv` of workers, or `MultiSyncCollector`). Each worker's env is the task's TorchRL env
with `KeyframeHistory`; gymnasium wrappers in the worker give every episode its seed, turn an
exception into a recorded failure and film the first episodes.
"""

from __future__ import annotations

import json
import shutil
import tempfile
import time
import traceback
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

import gymnasium as gym
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import InitTracker, ParallelEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType

from kstar_rl.devices import resolve_device
from kstar_rl.envs import make_torchrl_env
from kstar_rl.envs.episode_wrappers import EpisodeErrors, FilmEpisodes, SeedSchedule
from kstar_rl.envs.ik_posture import IKPostureInAction
from kstar_rl.envs.tasks import check_task_options, make_task
from kstar_rl.evaluation.report import EpisodeResult, EvaluationReport
from kstar_rl.evaluation.settings import COLLECTORS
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
from kstar_rl.observation import PolicyObservation
from kstar_rl.transforms import InstructionFeatures, KeyframeHistory, frame_ranks_from_spec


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
    env = make_torchrl_env(task, render_mode=render_mode, wrappers=wrappers, **env_kwargs)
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


def evaluate_locally(
    model: KStarDiffuser,
    task: str,
    episodes: int,
    first_seed: int,
    steps: int | None,
    video_episodes: int,
    out_dir: str | Path | None,
    progress,
    workers: int,
    collector: str,
    sampler: str | None,
    task_options: dict,
    ik_posture: bool,
    device: str | torch.device | None,
    n_execute: int,
    ensemble: float | None,
) -> EvaluationReport:
    """`evaluate`'s local backend: the seeds through a TorchRL collector over ``workers``
    envs of this machine (arguments checked by `evaluate`)."""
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


def check_arguments(task: str, episodes: int, task_options: dict) -> None:
    """Refuse a call's own values in the calling process, before any worker starts (the
    settings checked themselves: `EvalSettings`)."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    check_task_options(task, task_options)  # a bad option fails here, not in a worker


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
