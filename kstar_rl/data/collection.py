"""Collecting expert demonstrations into a store: parallel, resumable, failures recorded.

Seeds are tried in increasing order from ``first_seed``; a seed whose episode is already in the
store, or that failed before, is skipped, so rerunning after an interruption goes on where the
last committed episode left off. Rollouts run in worker processes; the parent alone writes,
in seed order, so a collection is the same whatever the number of workers. Only successful
episodes without arm-arm contact are stored; a failed one, one whose arms touched, or one whose
rollout raised, is recorded in the store's ``collection`` attribute with its reason and
collection goes on.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from kstar_rl.data.episodes import episode_frames
from kstar_rl.data.zarr_storage import ZarrStorage
from kstar_rl.envs.cameras import CameraConfig, recorded_zoom, zoom_pairs
from kstar_rl.envs.controller import ControllerConfig
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.registration import make_gym_env
from kstar_rl.envs.scene import CAMERAS
from kstar_rl.envs.tasks import check_task_options, make_task
from kstar_rl.keys import SELF_COLLISION
from kstar_rl.observation import PolicyObservation
from kstar_rl.provenance import code_commit
from kstar_rl.ray_cluster import connect
from kstar_rl.setting_checks import check_integers

BACKENDS = ("local", "ray")
MAX_ROUNDS = 100  # give up when this many rounds of seeds commit nothing new


@dataclass(frozen=True)
class CollectionConfig:
    task: str
    episodes: int
    first_seed: int = 0
    workers: int = 1
    cameras: tuple[str, ...] = ()
    image_size: int = 128
    depth: bool = False
    points: bool = False  # world-frame point images (the vision encoder's point channels)
    zoom: tuple[tuple[str, float], ...] = ()  # cameras' centre crops (`CameraConfig.zoom`)
    # an expert episode whose arms touched each other is not a demonstration to imitate: it is
    # refused like a failure (its seed and keyframe recorded); True keeps such episodes
    keep_arm_contact: bool = False
    # "local": ``workers`` spawned processes; "ray": ``workers`` Ray actors on the cluster at
    # ``address`` (Ray's multiprocessing Pool; this process still writes the store)
    backend: str = "local"
    address: str | None = None
    # the task's constructor options as (name, value) pairs, e.g. (("start_posture", 0.3),)
    # for varied start postures (`kstar_rl.envs.arm_variation`)
    task_options: tuple[tuple[str, object], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "zoom", zoom_pairs(self.zoom))
        options = self.task_options
        pairs = tuple(sorted(options.items() if isinstance(options, dict) else options))
        object.__setattr__(self, "task_options", pairs)
        object.__setattr__(self, "cameras", tuple(self.cameras))
        check_task_options(self.task, dict(pairs))
        check_integers(self, ("episodes", "first_seed"), 0)
        check_integers(self, ("workers",), 1)
        check_integers(self, ("image_size",), 8)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown:
            raise ValueError(f"cameras {unknown} are not the scene's; expected some of {CAMERAS}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")

    @classmethod
    def for_policy(cls, task: str, episodes: int, observation: PolicyObservation, **kw):
        """Record what a policy observes (`KStarConfig.observation`): its cameras at its image
        size with its modalities (depth and points when it reads them)."""
        return cls(
            task,
            episodes,
            cameras=tuple(observation.cameras),
            image_size=observation.image_size or cls.image_size,
            depth=observation.depth,
            points=observation.points,
            zoom=observation.zoom,
            **kw,
        )

    @property
    def camera_config(self) -> CameraConfig:
        return CameraConfig(
            self.cameras,
            self.image_size,
            self.image_size,
            True,
            self.depth,
            self.points,
            self.zoom,
        )


@dataclass
class CollectionReport:
    committed: int  # episodes in the store at the end
    added: int  # episodes this run committed
    failed: dict[int, str] = field(default_factory=dict)  # this run's failed seeds -> reason
    seconds: float = 0.0


_WORKER_ENV: dict = {}


def _record(config: CollectionConfig, seed: int) -> tuple[int, dict | None, str]:
    """One expert rollout in a worker: (seed, frames or None, failure reason)."""
    try:
        if _WORKER_ENV.get("config") != config:
            env = make_gym_env(
                config.task,
                cameras=config.camera_config,
                image_size=config.image_size,
                record=True,
                task_options=dict(config.task_options),
            )
            _WORKER_ENV.update(config=config, env=env, expert=make_expert(env))
        episode = rollout(_WORKER_ENV["env"], _WORKER_ENV["expert"], seed)
        if not episode.success:
            return seed, None, f"expert failed after {episode.keyframe_steps} keyframes"
        touched = [k for k, info in enumerate(episode.infos) if info[SELF_COLLISION]]
        if touched and not config.keep_arm_contact:
            where = f"keyframe {touched[0] + 1} of {len(episode.infos)}"
            return seed, None, f"arm-arm contact in {where}"
        return seed, episode_frames(episode), ""
    except Exception as error:  # a bad episode is recorded, never fatal
        return seed, None, f"{type(error).__name__}: {error}"


def store_attributes(
    task: str, zoom: tuple[tuple[str, float], ...] = (), task_options: tuple = ()
) -> dict:
    """The dataset attributes of a new store for ``task`` (with its cameras' zoom and the
    task's options, if any)."""
    spec = make_task(task)
    attributes = {
        "robot": spec.robot,
        "task": task,
        "instruction": spec.instruction,
        "control_rate": round(1.0 / ControllerConfig().control_dt),
    }
    if zoom:
        attributes["camera_zoom"] = dict(zoom)
    if task_options:
        attributes["task_options"] = dict(task_options)
    return attributes


COLLECTED_BY = "collected_by"  # the store attribute: the commits whose code wrote its episodes


def record_collecting_code(storage: ZarrStorage) -> None:
    """Add this code's commit (`kstar_rl.provenance.code_commit`) to ``collected_by``."""
    commits = list(storage.attributes.get(COLLECTED_BY, []))
    if code_commit() not in commits:
        storage.set_attributes(**{COLLECTED_BY: [*commits, code_commit()]})


def collect(
    store: str,
    config: CollectionConfig,
    progress: Callable[[int, int], None] | None = None,
) -> CollectionReport:
    """Fill ``store`` up to ``config.episodes`` successful episodes of ``config.task``.

    ``progress(committed, failed)`` is called after every seed.
    """
    if config.episodes < 0 or config.workers < 1:
        raise ValueError(
            f"episodes must be >= 0 and workers >= 1, got {config.episodes}, {config.workers}"
        )
    if config.backend not in ("local", "ray"):
        raise ValueError(f"backend must be 'local' or 'ray', got {config.backend!r}")
    started = time.perf_counter()
    storage = ZarrStorage(
        store, mode="a", attributes=store_attributes(config.task, config.zoom, config.task_options)
    )
    if storage.attributes["task"] != config.task:
        raise ValueError(
            f"{store!r} holds {storage.attributes['task']!r} demonstrations, not {config.task!r}"
        )
    recorded = recorded_zoom(storage.attributes)
    if recorded != config.zoom:
        raise ValueError(
            f"{store!r} was recorded with camera zoom {dict(recorded) or 'none'}, this "
            f"collection asks for {dict(config.zoom) or 'none'}"
        )
    recorded_options = dict(storage.attributes.get("task_options", {}))
    if recorded_options != dict(config.task_options):
        raise ValueError(
            f"{store!r} was recorded with task options {recorded_options or 'none'}, this "
            f"collection asks for {dict(config.task_options) or 'none'}"
        )
    if storage.n_episodes < config.episodes:  # this code writes episodes into the store
        record_collecting_code(storage)
    history = dict(storage.attributes.get("collection", {}))
    known_failures = {int(s): r for s, r in history.get("failed_seeds", {}).items()}
    done = set(storage.episode_seeds.tolist()) | set(known_failures)
    report = CollectionReport(committed=storage.n_episodes, added=0)
    pool = _pool(config)
    try:
        for _ in range(MAX_ROUNDS):
            needed = config.episodes - storage.n_episodes
            if needed <= 0:
                break
            seeds = list(_untried(config.first_seed, done, needed + config.workers))
            results = (
                pool.imap(_star_record, [(config, s) for s in seeds])
                if pool
                else (_record(config, s) for s in seeds)
            )
            for seed, frames, reason in results:
                done.add(seed)
                if storage.n_episodes >= config.episodes:
                    continue  # an extra rollout of this round: not needed
                if frames is None:  # recorded before a later seed commits: a crash loses none
                    report.failed[seed] = known_failures[seed] = reason
                    storage.set_attributes(
                        collection={"failed_seeds": {str(s): r for s, r in known_failures.items()}}
                    )
                else:
                    storage.append_episode(frames, seed=seed)
                    report.added += 1
                if progress:
                    progress(storage.n_episodes, len(report.failed))
    finally:
        if pool:
            pool.terminate()
        else:  # rolled out in this process: release its renderer (EGL) now, not at exit
            _close_worker_env()
    report.committed = storage.n_episodes
    report.seconds = time.perf_counter() - started
    return report


def _close_worker_env() -> None:
    env = _WORKER_ENV.pop("env", None)
    _WORKER_ENV.clear()
    if env is not None:
        env.close()


def _star_record(args: tuple[CollectionConfig, int]) -> tuple[int, dict | None, str]:
    return _record(*args)


def _untried(first: int, done: set[int], count: int) -> Iterator[int]:
    seed = first
    while count > 0:
        if seed not in done:
            yield seed
            count -= 1
        seed += 1


def _pool(config: CollectionConfig):
    """The rollout workers: none for one local worker (this process), spawned processes, or
    Ray actors. Every episode comes back here and this process alone writes the store, so
    the store's crash safety does not depend on where the rollouts ran."""
    if config.backend == "ray":
        connect(config.address, config.workers)
        from ray.util.multiprocessing import Pool

        return Pool(processes=config.workers)
    if config.workers == 1:
        return None
    # spawn: each worker starts its own MuJoCo / GL state instead of inheriting the parent's
    return multiprocessing.get_context("spawn").Pool(config.workers)
