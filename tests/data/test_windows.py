"""Keyframe windows: the sampler's rows and padding, the transform's sample, the buffer."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from synthetic_data import ATTRIBUTES, synthetic_episode

from kstar_rl.data import (
    KeyframeRule,
    KeyframeWindow,
    KeyframeWindowSampler,
    ZarrStorage,
    keyframe_replay_buffer,
)


@pytest.fixture
def storage(store_path):
    rng = np.random.default_rng(0)
    writer = ZarrStorage(store_path, mode="a", attributes=ATTRIBUTES)
    writer.append_episode(synthetic_episode(rng, 20), keyframes=[5, 12, 19])
    writer.append_episode(synthetic_episode(rng, 10), keyframes=[9])
    return ZarrStorage(store_path, cache=True)


def test_window_rows_and_padding(storage):
    rows, history_pad, action_pad = KeyframeWindowSampler(2, 2, command_lag=None).windows(storage)
    # episode 0: keyframe sequence [0, 5, 12, 19] -> 3 anchors; episode 1: [20, 29] -> 1
    expected = [
        [0, 0, 0, 5, 12],
        [0, 0, 5, 12, 19],
        [0, 5, 12, 19, 19],
        [20, 20, 20, 29, 29],
    ]
    assert rows.tolist() == expected
    assert history_pad.tolist() == [
        [True, True, False],
        [True, False, False],
        [False, False, False],
        [True, True, False],
    ]
    assert action_pad.tolist() == [[False, False], [False, False], [False, True], [False, True]]
    rows0, history0, _ = KeyframeWindowSampler(0, 1, command_lag=None).windows(storage)
    assert rows0.tolist() == [[0, 5], [5, 12], [12, 19], [20, 29]]
    assert history0.shape == (4, 1) and not history0.any()
    # with command labels each row ends with the frames 8 before its targets, clipped to the
    # episode's start
    commanded, _, _ = KeyframeWindowSampler(2, 2).windows(storage)
    assert commanded.tolist() == [
        [0, 0, 0, 5, 12, 0, 4],
        [0, 0, 5, 12, 19, 4, 11],
        [0, 5, 12, 19, 19, 11, 11],
        [20, 20, 20, 29, 29, 21, 21],
    ]


def test_transform_builds_measured_actions_and_joint_targets(storage):
    rows, _, _ = KeyframeWindowSampler(2, 2, command_lag=None).windows(storage)
    frames = storage.get(rows)
    keys = ("joint_pos", "gripper")
    sample = KeyframeWindow(2, 2, observation_keys=keys, action_source="measured")(frames)
    assert sample.batch_size == torch.Size([4])
    assert sample["observation", "joint_pos"].shape == (4, 3, 4)
    assert sample["observation", "rgb", "front"].shape == (4, 3, 8, 8, 3)
    action = sample["action"]
    assert action.shape == (4, 2, 16)
    target = frames[1, 3]  # anchor 1's first target is frame 12
    np.testing.assert_array_equal(action[1, 0, :7].numpy(), target["tcp_pose"][0].numpy())
    np.testing.assert_array_equal(action[1, 0, 7].numpy(), target["gripper_command"][0].numpy())
    np.testing.assert_array_equal(action[1, 0, 8:15].numpy(), target["tcp_pose"][1].numpy())
    np.testing.assert_array_equal(
        sample["target_joint_pos"][1, 0].numpy(), target["joint_pos"].numpy()
    )
    with pytest.raises(ValueError, match=r"needs frames of shape \[B, 5\]"):
        KeyframeWindow(2, 2, action_source="measured")(frames[:, :4])
    with pytest.raises(KeyError, match="object_state"):
        KeyframeWindow(2, 2, action_source="measured")(frames)  # synthetic: no object_state


def test_transform_reads_commanded_actions_before_each_target(storage):
    rows, _, _ = KeyframeWindowSampler(2, 2).windows(storage)
    frames = storage.get(rows)
    sample = KeyframeWindow(2, 2, observation_keys=("joint_pos",))(frames)
    assert sample["action"].shape == (4, 2, 16)
    # anchor 1 targets frames 12 and 19: labels are the commands stored at frames 4 and 11,
    # joint targets the IK solutions of those commands, stored beside them
    every = storage.get(torch.arange(len(storage)))
    torch.testing.assert_close(sample["action"][1], every["action"][[4, 11]])
    torch.testing.assert_close(sample["target_joint_pos"][1], every["joint_command"][[4, 11]])
    # the old target, the joints measured at the keyframes themselves, as a switch
    measured = KeyframeWindow(2, 2, observation_keys=("joint_pos",), joint_target="measured")
    torch.testing.assert_close(
        measured(frames)["target_joint_pos"][1], every["joint_pos"][[12, 19]]
    )
    with pytest.raises(ValueError, match="joint_target must be one of"):
        KeyframeWindow(2, 2, joint_target="reached")
    with pytest.raises(ValueError, match=r"needs frames of shape \[B, 7\]"):
        KeyframeWindow(2, 2)(frames[:, :5])
    with pytest.raises(ValueError, match="action_source"):
        KeyframeWindow(2, 2, action_source="reached")


def test_replay_buffer_samples(storage):
    rb = keyframe_replay_buffer(
        storage, batch_size=32, history=1, chunk=2, observation_keys=("tcp_pose", "gripper")
    )
    torch.manual_seed(0)
    batch = rb.sample()
    assert batch.batch_size == torch.Size([32])
    assert batch["observation", "tcp_pose"].shape == (32, 2, 2, 7)
    assert batch["history_is_pad"].shape == (32, 2) and batch["action_is_pad"].shape == (32, 2)
    # masks agree with the rows that were read: a padded target repeats the previous one
    index = batch["index"]
    repeated = index[:, 3] == index[:, 2]
    assert torch.equal(batch["action_is_pad"][:, 1], repeated)
    torch.manual_seed(0)
    again = rb.sample()
    assert torch.equal(again["index"], index)  # seeded sampling is reproducible
    with pytest.raises(RuntimeError, match="doesn't allow writing"):
        rb.extend(storage.get(slice(0, 5)))


def test_anchor_last_holds_the_final_keyframe(storage):
    plain, _, plain_pad = KeyframeWindowSampler(2, 2, command_lag=None).windows(storage)
    rows, history_pad, action_pad = KeyframeWindowSampler(
        2, 2, command_lag=None, anchor_last=True
    ).windows(storage)
    # one more anchor per episode, at its last keyframe (19 and 29), targets that keyframe
    assert rows.tolist() == [
        *plain[:3].tolist(),
        [5, 12, 19, 19, 19],
        plain[3].tolist(),
        [20, 20, 29, 29, 29],
    ]
    assert history_pad[3].tolist() == [False, False, False]
    assert history_pad[5].tolist() == [True, False, False]
    # holding is a label, not padding; the earlier anchors keep their padding
    assert action_pad.tolist() == [
        *plain_pad[:3].tolist(),
        [False, False],
        plain_pad[3].tolist(),
        [False, False],
    ]
    commanded, _, _ = KeyframeWindowSampler(2, 2, anchor_last=True).windows(storage)
    assert commanded[3, 5:].tolist() == [19 - 8, 19 - 8]  # the command holding there


def test_window_table_follows_writes_and_the_buffer_generator(store_path):
    """The sampler's cache keys on `ZarrStorage.revision` (TorchRL's storage revision, which a
    TorchRL change could stop bumping) and draws with the generator the buffer was given."""
    rng = np.random.default_rng(0)
    storage = ZarrStorage(store_path, mode="a", attributes=ATTRIBUTES)
    storage.append_episode(synthetic_episode(rng, 20), keyframes=[5, 12, 19])
    sampler = KeyframeWindowSampler(1, 1, command_lag=None)
    before, revision = len(sampler.windows(storage)[0]), storage.revision
    storage.append_episode(synthetic_episode(rng, 10), keyframes=[4, 9])
    assert storage.revision > revision
    assert len(sampler.windows(storage)[0]) == before + 2
    # a keyframe rewrite keeps the length: only the revision tells the cache
    stale = sampler.windows(storage)[0]
    storage.rewrite_keyframes(KeyframeRule(velocity_threshold=10.0, rest_threshold=5.0))
    fresh = KeyframeWindowSampler(1, 1, command_lag=None).windows(storage)[0]
    assert len(fresh) != len(stale)
    torch.testing.assert_close(sampler.windows(storage)[0], fresh)

    buffer = keyframe_replay_buffer(
        storage, batch_size=64, history=1, chunk=1, observation_keys=("tcp_pose",)
    )
    draws = []
    for seed in (3, 3, 4):
        buffer.set_rng(torch.Generator().manual_seed(seed))
        torch.manual_seed(len(draws))  # the global generator differs each time: not used
        draws.append(buffer.sample()["index"])
    assert torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])


@pytest.mark.parametrize("cache", [True, False])
def test_anchor_only_images_equal_the_windows_newest_and_read_a_seventh(storage, cache):
    path = storage.store_path
    keys = ("tcp_pose", "gripper")
    full = keyframe_replay_buffer(
        ZarrStorage(path, cache=cache), batch_size=16, observation_keys=keys
    )
    lean_storage = ZarrStorage(path, cache=cache)
    read_rows = []
    if not cache:
        read = lean_storage._reader.read

        def counting(key, array, rows):
            if key.startswith("rgb/"):
                read_rows.append(len(rows))
            return read(key, array, rows)

        lean_storage._reader.read = counting
    lean = keyframe_replay_buffer(
        lean_storage, batch_size=16, observation_keys=keys, image_history=False
    )
    torch.manual_seed(3)
    a = full.sample()
    torch.manual_seed(3)
    b = lean.sample()
    assert torch.equal(a["index"], b["index"])
    assert a["observation", "rgb", "front"].shape == (16, 3, 8, 8, 3)
    assert b["observation", "rgb", "front"].shape == (16, 1, 8, 8, 3)
    assert torch.equal(
        b["observation", "rgb", "front"][:, 0], a["observation", "rgb", "front"][:, -1]
    )
    for key in ("action", "target_joint_pos", ("observation", "tcp_pose")):
        assert torch.equal(a[key], b[key])
    if not cache:  # the anchors' frames only, not every frame of the windows
        anchors, everything = (len(torch.unique(i)) for i in (a["index"][:, 2], a["index"]))
        assert sum(read_rows) == anchors < everything
    with pytest.raises(
        ValueError, match="already serves windows whose images are read at column 2"
    ):
        keyframe_replay_buffer(lean_storage, observation_keys=keys)


def test_start_weight_draws_episode_starts_that_much_more_often(storage):
    # windows 0 (episode 0's start) and 3 (episode 1's) are starts; 1 and 2 are not
    sampler = KeyframeWindowSampler(2, 2, command_lag=None, start_weight=4.0)
    assert sampler.weights(storage).tolist() == [4.0, 1.0, 1.0, 4.0]
    assert KeyframeWindowSampler(0, 1).weights(storage).tolist() == [1.0, 1.0, 1.0, 1.0]
    sampler._rng = torch.Generator().manual_seed(0)  # what ReplayBuffer.set_rng sets
    rows, pads = sampler.sample(storage, 20000)
    first = rows[:, 2]  # the anchor's frame
    share = torch.isin(first, torch.tensor([0, 20])).double().mean().item()
    assert share == pytest.approx(8 / 10, abs=0.01)  # (4 + 4) / (4 + 1 + 1 + 4)
    assert pads["history_is_pad"][first == 0].all(dim=0).tolist() == [True, True, False]
    # the default keeps the uniform draw (the same stream as before the option existed)
    uniform = KeyframeWindowSampler(2, 2, command_lag=None)
    uniform._rng = torch.Generator().manual_seed(0)
    expected = torch.randint(4, (50,), generator=torch.Generator().manual_seed(0))
    assert torch.equal(uniform.sample(storage, 50)[0], uniform.windows(storage)[0][expected])
    for bad in (0, -1.0, True):
        with pytest.raises(ValueError, match="start_weight must be a number > 0"):
            KeyframeWindowSampler(2, 2, start_weight=bad)


def test_shards_splits_and_refusals_of_the_sampler(storage):
    """Which episodes a sampler draws (data-parallel shards, a held-out split, a split alone),
    its state and every refused setting, by name."""
    anchors = {0: [0, 5, 12], 1: [20]}  # each episode's anchor frames (history 0, chunk 1)

    def anchors_of(sampler):
        return sampler.windows(storage)[0][:, 0].tolist()

    assert anchors_of(KeyframeWindowSampler(0, 1, shard=(0, 2))) == anchors[0]
    assert anchors_of(KeyframeWindowSampler(0, 1, shard=(1, 2))) == anchors[1]
    assert KeyframeWindowSampler(0, 1, shard=(1, 2)).episodes(storage) == [1]
    assert anchors_of(KeyframeWindowSampler(0, 1, held_out=[0])) == anchors[1]
    assert anchors_of(KeyframeWindowSampler(0, 1, only=[0])) == anchors[0]
    assert KeyframeWindowSampler(0, 1, only=[0, 1], held_out=[1]).episodes(storage) == [0]
    empty = (
        r"^shard \(0, 1\) of the storage \(2 episodes\) holds no keyframe window \(no episode "
        r"with keyframes\)$"
    )
    with pytest.raises(RuntimeError, match=empty):
        KeyframeWindowSampler(0, 1, held_out=[0, 1]).windows(storage)
    assert KeyframeWindowSampler(2, 3, command_lag=None).window == 6  # n + 1 + m
    assert KeyframeWindowSampler(2, 3, command_lag=0).window == 9  # and a command per target

    sampler = KeyframeWindowSampler(1, 3, command_lag=4, anchor_last=True, start_weight=2.0)
    state = sampler.state_dict()
    assert state == {
        "history": 1, "chunk": 3, "command_lag": 4, "anchor_last": True, "start_weight": 2.0
    }  # fmt: skip
    KeyframeWindowSampler(1, 3).load_state_dict(state)  # the same windows' shape: accepted
    mismatch = "state_dict is for history 1, chunk 3; this sampler has 2, 3"
    with pytest.raises(ValueError, match=mismatch):
        KeyframeWindowSampler(2, 3).load_state_dict(state)
    with pytest.raises(ValueError, match="this sampler has 1, 2"):
        KeyframeWindowSampler(1, 2).load_state_dict(state)
    assert repr(sampler) == (
        "KeyframeWindowSampler(history=1, chunk=3, command_lag=4, anchor_last=True, "
        "start_weight=2.0)"
    )
    refused = {
        "history must be >= 0 and chunk >= 1, got -1, 2": dict(history=-1, chunk=2),
        "history must be >= 0 and chunk >= 1, got 2, 0": dict(history=2, chunk=0),
        r"0 <= index < count, got \(2, 2\)": dict(shard=(2, 2)),
        r"0 <= index < count, got \(-1, 2\)": dict(shard=(-1, 2)),
        r"0 <= index < count, got \(0, 0\)": dict(shard=(0, 0)),
        "command_lag must be >= 0 or None, got -1": dict(command_lag=-1),
    }
    for message, settings in refused.items():
        with pytest.raises(ValueError, match=message):
            KeyframeWindowSampler(**settings)
    assert KeyframeWindowSampler(0, 1, command_lag=0).window == 3  # 0 and (0, 1) are fine
    assert KeyframeWindowSampler(0, 1, shard=(0, 1)).shard == (0, 1)
    defaults = KeyframeWindowSampler()
    assert (defaults.history, defaults.chunk) == (2, 2)


def test_the_window_table_is_per_storage_and_weighted_draws_follow_the_buffers_generator(
    store_path, tmp_path
):
    """Two stores of one length get their own windows from one sampler; a keyframe at an
    episode's first frame is its start, not a second anchor; weighted draws are reproducible
    from the sampler's generator."""
    rng = np.random.default_rng(3)
    other = ZarrStorage(str(tmp_path / "other.zarr"), mode="a", attributes=ATTRIBUTES)
    other.append_episode(synthetic_episode(rng, 20), keyframes=[0, 9, 19])  # 0: the start
    first = ZarrStorage(store_path, mode="a", attributes=ATTRIBUTES)
    first.append_episode(synthetic_episode(rng, 20), keyframes=[5, 12, 19])
    sampler = KeyframeWindowSampler(0, 1, command_lag=None)
    assert sampler.windows(first)[0].tolist() == [[0, 5], [5, 12], [12, 19]]
    assert sampler.windows(other)[0].tolist() == [[0, 9], [9, 19]]
    weighted = KeyframeWindowSampler(0, 1, command_lag=None, start_weight=3.0)
    draws = []
    for _ in range(2):
        weighted._rng = torch.Generator().manual_seed(11)
        torch.manual_seed(len(draws))  # torch's own stream differs between the two
        draws.append(weighted.sample(first, 64)[0])
    assert torch.equal(draws[0], draws[1])


def test_the_transform_names_what_it_refuses(storage):
    """Each refusal of `KeyframeWindow` names the value and what was expected."""
    rows, _, _ = KeyframeWindowSampler(2, 2).windows(storage)
    frames = storage.get(rows)
    with pytest.raises(ValueError, match="history must be >= 0 and chunk >= 1, got -1, 2"):
        KeyframeWindow(-1, 2)
    with pytest.raises(ValueError, match="history must be >= 0 and chunk >= 1, got 2, 0"):
        KeyframeWindow(2, 0)
    with pytest.raises(
        ValueError, match=r"action_source must be one of \('command', 'measured'\), got 'x'"
    ):
        KeyframeWindow(2, 2, action_source="x")
    with pytest.raises(
        ValueError, match=r"joint_target must be one of \('label', 'measured'\), got 'x'"
    ):
        KeyframeWindow(2, 2, joint_target="x")
    shape = (
        r"KeyframeWindow\(history=2, chunk=2, action_source='command'\) needs frames of "
        r"shape \[B, 7\], got \[4, 5\]"
    )
    with pytest.raises(ValueError, match=shape):
        KeyframeWindow(2, 2)(frames[:, :5])
    with pytest.raises(ValueError, match=r"got \[7\]"):
        KeyframeWindow(2, 2)(frames[0])
    lacking = (
        "window frames lack 'joint_command', the joints the controller's IK solved for each "
        "command (the kinematic target of commanded labels); the store predates it: collect it "
        "again (recipes/collect_demos.py) or train with joint_target='measured'"
    )
    with pytest.raises(KeyError, match=f'^"{re.escape(lacking)}"$'):
        KeyframeWindow(2, 2, observation_keys=("joint_pos",))(frames.exclude("joint_command"))
    no_joint_target = KeyframeWindow(2, 2, observation_keys=("joint_pos",), joint_target="measured")
    assert not no_joint_target.reads_joint_command
    assert no_joint_target(frames.exclude("joint_command"))["target_joint_pos"].shape == (4, 2, 4)
    with pytest.raises(KeyError, match=r"window frames lack 'action' \(have \["):
        KeyframeWindow(2, 2, observation_keys=("joint_pos",))(frames.exclude("action"))
    catframes = (
        "^KeyframeWindow shapes replay-buffer samples; in an env, build history with CatFrames$"
    )
    with pytest.raises(RuntimeError, match=catframes):
        KeyframeWindow(2, 2)._call(frames[:, 0])
    assert repr(KeyframeWindow(1, 3)) == "KeyframeWindow(history=1, chunk=3)"
    assert (KeyframeWindow().history, KeyframeWindow().chunk) == (2, 2)  # the paper's n and m
    assert KeyframeWindow(0, 1).window == 3  # no history: accepted
    measured = KeyframeWindow(2, 2, observation_keys=("joint_pos",), action_source="measured")
    assert measured(
        storage.get(KeyframeWindowSampler(2, 2, command_lag=None).windows(storage)[0]).exclude(
            "action"
        )
    )["action"].shape == (4, 2, 16)  # no command needed
    assert (
        KeyframeWindow(1, 3).window == 8
        and KeyframeWindow(1, 3, action_source="measured").window == 5
    )
