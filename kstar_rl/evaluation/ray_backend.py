"""Evaluation episodes sharded over a Ray cluster (``evaluate(..., backend="ray")``).

The wanted seeds are cut into ``workers`` contiguous shards; each shard is a Ray task that
runs the library's own evaluation (a TorchRL `Collector` over one env, the same actor) on its
seeds and returns their `EpisodeResult` s. Because the actor draws each row's noise from its
own seeded generator, an episode's result does not depend on which worker ran it: the per-episode
results equal the local backend's. A task whose worker process dies is run again by Ray
(``max_retries``) on a live worker, and a shard's results arrive only when it finished, so no
episode is lost or counted twice.

TorchRL's `RayCollector` is not used: it streams frames from long-lived collector actors, and an
actor that dies takes its open episodes and its place in the seed schedule with it, with no
hook to run them again; tasks over seed shards get that from Ray itself.

Ray is the ``ray`` extra. ``address`` joins a running cluster (``"auto"``, ``"ray://host:10001"``;
default: the ``RAY_ADDRESS`` variable, else a local Ray started once per process and left
running for later evaluations). ``out_dir`` must be a folder every node can write (shared
storage) when the cluster has several machines.
"""

from __future__ import annotations

import copy
import os
import shutil
import time
from pathlib import Path

from kstar_rl.evaluation.local import evaluate_locally
from kstar_rl.evaluation.report import EpisodeResult, EvaluationReport
from kstar_rl.modules import KStarDiffuser
from kstar_rl.ray_cluster import connect

MAX_RETRIES = 3  # runs of a shard whose worker died, after the first


def shards(first_seed: int, episodes: int, workers: int) -> list[tuple[int, int]]:
    """``workers`` contiguous (first seed, count) shards of the wanted seeds, none empty."""
    workers = max(1, min(workers, episodes))
    base, extra = divmod(episodes, workers)
    out, seed = [], first_seed
    for w in range(workers):
        count = base + (w < extra)
        out.append((seed, count))
        seed += count
    return out


def _evaluate_shard(model, task, first_seed, count, video_episodes, out_dir, options):
    """One shard, in a Ray worker: the local evaluation of seeds first_seed .. + count - 1."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    report = evaluate_locally(
        model,
        task,
        count,
        first_seed=first_seed,
        video_episodes=video_episodes,
        out_dir=out_dir,
        progress=None,
        workers=1,
        device=None,
        **options,
    )
    return report.episodes, report.video


def evaluate_on_ray(
    model: KStarDiffuser,
    task: str,
    episodes: int,
    first_seed: int,
    workers: int,
    video_episodes: int,
    out_dir: str | Path | None,
    address: str | None = None,
    progress=None,
    **options,
) -> EvaluationReport:
    """`evaluate`'s Ray backend (module docstring); ``options`` are `evaluate`'s own."""
    ray = connect(address, workers)
    started = time.perf_counter()
    remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(
        _evaluate_shard
    )
    on_cpu = next(model.parameters()).device.type == "cpu"
    model_ref = ray.put((model if on_cpu else copy.deepcopy(model).cpu()).eval())
    pending = {}
    for index, (seed, count) in enumerate(shards(first_seed, episodes, workers)):
        filmed = max(0, min(count, video_episodes - (seed - first_seed)))
        shard_dir = None if out_dir is None else str(Path(out_dir) / f"shard{index}")
        ref = remote.remote(model_ref, task, seed, count, filmed, shard_dir, options)
        pending[ref] = shard_dir
    results: dict[int, EpisodeResult] = {}
    videos: list[str] = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        shard_dir = pending.pop(ready[0])
        shard_episodes, video = ray.get(ready[0])
        for result in shard_episodes:
            if result.seed in results:
                raise RuntimeError(f"seed {result.seed} was reported twice")
            results[result.seed] = result
        videos += _gather_videos(video, out_dir)
        if shard_dir is not None:
            shutil.rmtree(shard_dir, ignore_errors=True)
        if progress:
            progress(len(results), episodes)
    report = EvaluationReport(task)
    report.episodes = [results[s] for s in range(first_seed, first_seed + episodes)]
    report.seconds = time.perf_counter() - started
    report.video = ", ".join(videos) or None
    if out_dir is not None:
        report.write_json(Path(out_dir) / f"{task}_evaluation.json")
    return report


def _gather_videos(video: str | None, out_dir) -> list[str]:
    """A shard's films moved up into ``out_dir``, where the local backend writes them."""
    if not video or out_dir is None:
        return []
    moved = []
    for path in video.split(", "):
        target = Path(out_dir) / Path(path).name
        shutil.move(path, target)
        moved.append(str(target))
    return moved
