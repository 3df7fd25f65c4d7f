"""The kinematic module's joint targets reach the action labels they stand for."""

import numpy as np
import pytest
import torch

from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.data.episodes import episode_frames
from kstar_rl.data.target_consistency import target_errors
from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.keys import IK_FAILURE, JOINT_COMMAND

ATTRIBUTES = {"robot": "panda", "task": "lift_ball", "control_rate": 50}


@pytest.fixture(scope="module")
def lift_ball_store(tmp_path_factory):
    """Two recorded lift_ball demonstrations (the ball is pressed by both hands: the reached
    joints miss the commanded squeeze) and whether every keyframe's IK succeeded."""
    env = BimanualEnv("lift_ball", record=True)
    path = str(tmp_path_factory.mktemp("targets") / "lift_ball.zarr")
    storage = ZarrStorage(path, mode="a", attributes=ATTRIBUTES)
    ik_ok = True
    for seed in (0, 1):
        episode = rollout(env, make_expert(env), seed)
        assert episode.success
        ik_ok &= not any(info[IK_FAILURE].any() for info in episode.infos)
        storage.append_episode(episode_frames(episode), seed=seed)
    env.close()
    return path, ik_ok


def test_fk_of_label_targets_is_the_commanded_keyframe(lift_ball_store):
    path, ik_ok = lift_ball_store
    assert ik_ok, "the expert's keyframes must all be solvable for this check"
    errors = target_errors(path, "label")
    assert len(errors.errors) >= 8  # two episodes of four keyframes with a next one
    assert errors.errors.max() < 0.005  # within 5 mm at every keyframe


def test_measured_targets_miss_the_pressed_commands(lift_ball_store):
    """The check above can fail: the measured joints (the old target) miss the squeeze."""
    errors = target_errors(lift_ball_store[0], "measured")
    assert errors.share_above(0.005) > 0.3
    assert errors.errors.max() > 0.02


def test_windows_read_the_ik_solution_at_the_command_frame(lift_ball_store):
    storage = ZarrStorage(lift_ball_store[0], mode="r")
    buffer = keyframe_replay_buffer(storage, batch_size=8, history=1, chunk=2)
    rows, _, _ = buffer.sampler.windows(storage)
    batch = buffer.transform(storage[rows.reshape(-1)].reshape(rows.shape))
    commanded = storage[rows[:, -2:].reshape(-1)].get(JOINT_COMMAND).reshape(len(rows), 2, -1)
    torch.testing.assert_close(batch.get("target_joint_pos"), commanded)


def test_a_store_without_joint_commands_is_refused_by_name(tmp_path, lift_ball_store):
    source = ZarrStorage(lift_ball_store[0], mode="r")
    start, end = source.episode_bounds(0)
    frames = source.get(slice(start, end)).exclude(JOINT_COMMAND, "episode")
    old = ZarrStorage(str(tmp_path / "old.zarr"), mode="a", attributes=ATTRIBUTES)
    old.append_episode(frames.to_dict(), keyframes=source.keyframes(0) - start)
    buffer = keyframe_replay_buffer(old, batch_size=4)
    with pytest.raises(KeyError, match=r"joint_command.*collect it again.*joint_target='measured'"):
        buffer.sample()
    measured = keyframe_replay_buffer(
        str(tmp_path / "old.zarr"), batch_size=4, joint_target="measured"
    )
    assert np.isfinite(measured.sample().get("target_joint_pos").numpy()).all()
