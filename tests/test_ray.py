"""Ray: collection on two actors writes the same store as a local one, and two evaluation
workers give the local backend's per-episode results for the same seeds, with one worker
process killed mid-evaluation (its shard runs again: every episode reported once)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.evaluation.ray_backend import shards
from kstar_rl.modules import KStarConfig, KStarDiffuser

ray = pytest.importorskip("ray")


def shard_processes() -> list[int]:
    """PIDs of the Ray workers running an evaluation shard (Ray titles a busy worker's process
    ``ray::<task>``)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(b"ray::_evaluate_shard"):
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def test_shards_cover_the_seeds_once():
    assert shards(100, 5, 2) == [(100, 3), (103, 2)]
    assert shards(0, 1, 4) == [(0, 1)]


@pytest.mark.slow  # Ray's start and its workers' imports: a minute; .ci/run runs it after make test
def test_ray_results_equal_the_local_ones_with_a_worker_killed(tmp_path):
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    kwargs = dict(episodes=4, video_episodes=0, steps=2)  # two episodes a shard: time to see one
    local = evaluate(model, "lift_ball", workers=1, **kwargs)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    killed = []

    def kill_one():  # as soon as a shard runs, kill its worker process
        deadline = time.time() + 400
        while time.time() < deadline and not killed:
            for pid in shard_processes():
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:  # its shard ended and Ray reaped the idle worker
                    continue
                killed.append(pid)
                break
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    try:
        on_ray = evaluate(model, "lift_ball", workers=2, backend="ray", out_dir=tmp_path, **kwargs)
    finally:
        ray.shutdown()
    killer.join(timeout=1)
    assert killed, "no shard was seen running"
    assert [e.seed for e in on_ray.episodes] == [e.seed for e in local.episodes]
    assert on_ray.episodes == local.episodes  # success, keyframes, IK, collisions per episode
    assert (tmp_path / "lift_ball_evaluation.json").is_file()
    with pytest.raises(ValueError, match="backend must be one of"):
        evaluate(model, "lift_ball", episodes=1, backend="dask")


@pytest.mark.slow  # Ray's start; .ci/run runs it after make test
def test_collection_on_ray_writes_the_local_store(tmp_path):
    """Rollouts on two Ray actors, the store written here: the same episodes, seeds and
    keyframes as a local collection."""
    local, remote = str(tmp_path / "local.zarr"), str(tmp_path / "ray.zarr")
    collect(local, CollectionConfig("lift_ball", 2))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        report = collect(remote, CollectionConfig("lift_ball", 2, workers=2, backend="ray"))
    finally:
        ray.shutdown()
    assert report.committed == 2
    a, b = ZarrStorage(local), ZarrStorage(remote)
    assert sorted(b.episode_seeds.tolist()) == sorted(a.episode_seeds.tolist())
    order = np.argsort(b.episode_seeds)
    for episode_b, episode_a in zip(order, np.argsort(a.episode_seeds), strict=True):
        sa, ea = a.episode_bounds(int(episode_a))
        sb, eb = b.episode_bounds(int(episode_b))
        np.testing.assert_array_equal(
            b.get(torch.arange(sb, eb))["joint_pos"].numpy(),
            a.get(torch.arange(sa, ea))["joint_pos"].numpy(),
        )
        np.testing.assert_array_equal(
            b.keyframes(int(episode_b)) - sb, a.keyframes(int(episode_a)) - sa
        )
