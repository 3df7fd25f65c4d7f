"""Collecting expert demonstrations: contents, failures, resume, and a real kill -9."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kstar_rl.data import ZarrStorage, episode_frames
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.keys import SELF_COLLISION

ROOT = Path(__file__).resolve().parents[2]
LIFT_BALL_FAILING_SEED = 56  # the one seed of 0..99 the lift_ball expert fails (docs/tasks.md)


def start_collection(out: Path, episodes: int, stderr) -> subprocess.Popen:
    """The collection recipe on lift_ball in its own process, as a user would start it."""
    command = [
        sys.executable,
        str(ROOT / "recipes" / "collect_demos.py"),
        "tasks=[lift_ball]",
        f"episodes={episodes}",
        f"out={out}",
        "progress=false",
    ]
    return subprocess.Popen(
        command,
        cwd=ROOT,
        env={**os.environ, "MUJOCO_GL": "egl"},
        stdout=subprocess.DEVNULL,
        stderr=stderr,
    )


def test_episode_frames_mark_the_action_taken_at_each_frame():
    env = BimanualEnv("lift_ball", record=True)
    episode = rollout(env, make_expert(env), 0)
    frames = episode_frames(episode)
    ends = episode.trajectory["keyframe_ends"]
    assert frames["joint_pos"].dtype == np.float32 and frames["time"].dtype == np.float64
    np.testing.assert_array_equal(frames["action"][0], episode.actions[0])
    np.testing.assert_array_equal(frames["action"][ends[0]], episode.actions[1])
    np.testing.assert_array_equal(frames["action"][ends[0] - 1], episode.actions[0])
    np.testing.assert_array_equal(frames["action"][-1], episode.actions[-1])


def test_collect_keeps_successes_records_failures_and_resumes(tmp_path):
    store = str(tmp_path / "lift_ball.zarr")
    config = CollectionConfig("lift_ball", episodes=2, first_seed=LIFT_BALL_FAILING_SEED)
    report = collect(store, config)
    assert report.added == 2 and report.committed == 2
    assert list(report.failed) == [LIFT_BALL_FAILING_SEED]
    storage = ZarrStorage(store)
    assert storage.episode_seeds.tolist() == [57, 58]
    assert storage.attributes["task"] == "lift_ball" and storage.attributes["control_rate"] == 50
    assert storage.attributes["instruction"] == "Lift the ball."
    assert "56" in storage.attributes["collection"]["failed_seeds"]
    assert len(storage.keyframes(0)) >= 3
    more = collect(store, CollectionConfig("lift_ball", 3, first_seed=LIFT_BALL_FAILING_SEED))
    assert more.added == 1 and not more.failed  # 56 is known to fail: not retried
    assert ZarrStorage(store).episode_seeds.tolist() == [57, 58, 59]
    with pytest.raises(ValueError, match="holds 'lift_ball' demonstrations, not 'push_box'"):
        collect(store, CollectionConfig("push_box", 1))


def test_kill_9_loses_no_committed_episode_and_collection_resumes(tmp_path):
    out = tmp_path / "demos"
    store = str(out / "lift_ball.zarr")
    child = start_collection(out, 40, stderr=subprocess.PIPE)
    seen, deadline = None, time.monotonic() + 240
    try:
        while time.monotonic() < deadline and child.poll() is None:
            try:
                storage = ZarrStorage(store)
            except Exception:  # not created yet
                time.sleep(0.2)
                continue
            if storage.n_episodes >= 3:
                seen = storage.get(slice(0, len(storage))), storage.episode_seeds
                os.kill(child.pid, signal.SIGKILL)  # mid-collection: the next episode is on its way
                break
            time.sleep(0.1)
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
    assert seen is not None, child.stderr.read().decode()[-2000:]
    assert child.returncode == -signal.SIGKILL
    frames, seeds = seen
    after = ZarrStorage(store)
    assert after.n_episodes >= len(seeds)
    assert after.episode_seeds[: len(seeds)].tolist() == seeds.tolist()
    kept = after.get(slice(0, len(frames)))
    for key in ("joint_pos", "tcp_pose", "action"):
        np.testing.assert_array_equal(kept[key].numpy(), frames[key].numpy(), err_msg=key)
    target = after.n_episodes + 1
    report = collect(store, CollectionConfig("lift_ball", target))
    assert report.committed == target and report.added == 1
    resumed = ZarrStorage(store)
    assert resumed.episode_seeds.tolist() == list(range(target))  # no seed twice, none skipped
    np.testing.assert_array_equal(
        resumed.get(slice(0, len(frames)))["joint_pos"].numpy(), frames["joint_pos"].numpy()
    )


@pytest.mark.slow
def test_random_kills_of_a_real_collection_never_break_resume(tmp_path):
    """SIGKILL a real collection process at random moments, 12 times in a row, from the very
    first write on; after each kill the store (if any) reopens with its committed episodes
    unchanged, and the last run finishes the count with every seed once."""
    out = tmp_path / "demos"
    store = str(out / "lift_ball.zarr")
    rng = np.random.default_rng(0)
    committed: dict[int, np.ndarray] = {}
    for _ in range(12):
        child = start_collection(out, 12, stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(2.0, 9.0)))  # imports take ~4 s: some kills hit creation
        child.kill()
        child.wait()
        if not Path(store, "zarr.json").exists():
            continue
        storage = ZarrStorage(store)
        for episode, seed in enumerate(storage.episode_seeds.tolist()):
            start, end = storage.episode_bounds(episode)
            joints = storage.get(slice(start, end))["joint_pos"].numpy()
            if seed in committed:
                np.testing.assert_array_equal(joints, committed[seed])
            committed[seed] = joints
    report = collect(store, CollectionConfig("lift_ball", 12))
    assert report.committed == 12
    assert ZarrStorage(store).episode_seeds.tolist() == list(range(12))


def test_an_expert_episode_whose_arms_touched_is_refused_unless_kept(tmp_path, monkeypatch):
    """Arm-arm contact in a demonstration is refused like a failure, naming the keyframe."""
    import kstar_rl.data.collection as collection

    def touching_on_seed_57(env, expert, seed):
        episode = rollout(env, expert, seed)
        if seed == 57:
            episode.infos[1][SELF_COLLISION] = np.bool_(True)
        return episode

    monkeypatch.setattr(collection, "rollout", touching_on_seed_57)
    store = str(tmp_path / "refused.zarr")
    report = collect(store, CollectionConfig("lift_ball", episodes=2, first_seed=57))
    assert ZarrStorage(store).episode_seeds.tolist() == [58, 59]
    assert report.failed == {57: f"arm-arm contact in keyframe 2 of {report_keyframes(57)}"}
    kept = str(tmp_path / "kept.zarr")
    collect(kept, CollectionConfig("lift_ball", 2, first_seed=57, keep_arm_contact=True))
    assert ZarrStorage(kept).episode_seeds.tolist() == [57, 58]


def report_keyframes(seed: int) -> int:
    env = BimanualEnv("lift_ball")
    try:
        return rollout(env, make_expert(env), seed).keyframe_steps
    finally:
        env.close()
