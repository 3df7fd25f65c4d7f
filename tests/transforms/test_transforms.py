"""The policy-input transforms under TorchRL's transform contract: single env, parallel env,
compose, replay buffer, no env, inverse."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs import Compose, ParallelEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs import make_torchrl_env
from kstar_rl.robots import Kinematics, RobotGraph, make_robot
from kstar_rl.transforms import (
    GRAPH_NODES_KEY,
    TEXT_FEATURES_KEY,
    InstructionFeatures,
    KeyframeHistory,
    MinMaxNormalize,
    RobotGraphFeatures,
    frame_ranks_from_spec,
)
from kstar_rl.transforms.normalize import RANGE_EPS

KEYS = [("observation", k) for k in ("joint_pos", "gripper", "tcp_pose", "object_state")]


def policy_env(history: int = 2, task: str = "lift_ball"):
    env = make_torchrl_env(task, max_episode_steps=4)
    ranks = frame_ranks_from_spec(env.observation_spec, KEYS)
    robot = make_robot("panda")
    return TransformedEnv(
        env, Compose(KeyframeHistory(history, ranks), RobotGraphFeatures(robot, history))
    )


def reachable_action(td: TensorDict) -> torch.Tensor:
    """Each TCP 5 cm lower than now, same orientation, grippers open."""
    pose = td["observation", "tcp_pose"][..., -1, :, :].clone()  # newest timestep
    pose[..., 2] -= 0.05
    return torch.cat([pose, torch.ones(*pose.shape[:-1], 1)], -1).flatten(-2)


def test_single_env_history_and_graph_features():
    env = policy_env(history=2)
    check_env_specs(env, seed=0)
    td = env.reset(seed=1)
    joints = td["observation", "joint_pos"]
    assert joints.shape == (3, 14) and torch.equal(joints[0], joints[2])  # padded at reset
    assert td[GRAPH_NODES_KEY].shape == (42, 19)
    assert td["observation", "tcp_pose"].shape == (3, 2, 7)
    td["action"] = reachable_action(td)
    out = env.step(td)["next"]
    joints = out["observation", "joint_pos"]
    assert torch.equal(joints[0], joints[1]) and not torch.allclose(joints[1], joints[2], atol=1e-3)
    robot = make_robot("panda")
    direct = RobotGraph(robot, 2).features_from_joint_angles(joints, Kinematics(robot))
    torch.testing.assert_close(out[GRAPH_NODES_KEY], direct)


def test_graph_features_carry_the_history_with_one_fk_per_step():
    robot = make_robot("panda")
    transform = RobotGraphFeatures(robot, history=2)
    rows = []
    counting = transform.kinematics

    class Counting:
        def on(self, device):
            return self

        def __call__(self, angles):
            rows.append(angles.shape[-2])
            return counting(angles)

        def joint_positions_numpy(self, angles):  # the NumPy path of a few rows
            rows.append(angles.shape[-2])
            return counting.joint_positions_numpy(angles)

    transform.kinematics = Counting()
    lo, hi = robot.joint_limits.T
    stream = torch.as_tensor(np.random.default_rng(0).uniform(lo, hi, (6, 14)), dtype=torch.float32)
    reference = RobotGraph(robot, 2)
    for step in range(4):  # a history sliding by one keyframe per call
        history = stream[step : step + 3].unsqueeze(0)
        expected = reference.features_from_joint_angles(history, counting)
        torch.testing.assert_close(transform.node_features(history), expected, rtol=0, atol=1e-6)
    assert rows == [3, 1, 1, 1]
    reset = stream[[5, 5, 5]].unsqueeze(0)  # not a shifted history: computed whole
    expected = reference.features_from_joint_angles(reset, counting)
    torch.testing.assert_close(transform.node_features(reset), expected, rtol=0, atol=1e-6)
    assert rows[-1] == 3


def test_history_zero_keeps_a_time_dim():
    env = policy_env(history=0)
    td = env.reset(seed=0)
    assert td["observation", "joint_pos"].shape == (1, 14)
    assert td[GRAPH_NODES_KEY].shape == (14, 19)


def test_parallel_env():
    env = ParallelEnv(
        2, partial(make_torchrl_env, "lift_ball", max_episode_steps=4), mp_start_method="fork"
    )
    ranks = frame_ranks_from_spec(env.observation_spec[0], KEYS)
    env = TransformedEnv(
        env, Compose(KeyframeHistory(1, ranks), RobotGraphFeatures(make_robot("panda"), 1))
    )
    try:
        check_env_specs(env, seed=0)
        td = env.reset()
        assert td["observation", "joint_pos"].shape == (2, 2, 14)
        assert td[GRAPH_NODES_KEY].shape == (2, 28, 19)
    finally:
        env.close()


def test_replay_buffer_and_no_env(tmp_path):
    store = str(tmp_path / "lift_ball.zarr")
    collect(store, CollectionConfig("lift_ball", 2))
    storage = ZarrStorage(store, cache=True)
    stats = storage.statistics()
    normalize = MinMaxNormalize.from_statistics(stats, ["joint_pos", "tcp_pose"])
    graph = RobotGraphFeatures(make_robot("panda"), history=2)
    rb = keyframe_replay_buffer(storage, batch_size=8, transforms=[graph, normalize])
    batch = rb.sample()
    assert batch[GRAPH_NODES_KEY].shape == (8, 42, 19)
    joints = batch["observation", "joint_pos"]
    assert joints.min() >= -1 - 1e-5 and joints.max() <= 1 + 1e-5
    # no env: the same transforms on a plain TensorDict; the inverse undoes the forward
    raw = TensorDict({"observation": {"joint_pos": torch.tensor(stats["joint_pos"]["max"])}}, [])
    normalised = normalize(raw.clone())
    torch.testing.assert_close(normalised["observation", "joint_pos"], torch.ones(14))
    inverse = MinMaxNormalize.from_statistics(stats, [], inverse_keys=["joint_pos"])
    back = inverse.inv(TensorDict({"joint_pos": normalised["observation", "joint_pos"]}, []))
    torch.testing.assert_close(back["joint_pos"], raw["observation", "joint_pos"])
    nodes = graph(TensorDict({"observation": {"joint_pos": torch.zeros(5, 3, 14)}}, [5]))
    assert nodes[GRAPH_NODES_KEY].shape == (5, 42, 19)


def test_min_span_widens_only_narrow_ranges():
    """A feature held nearly still (span 0.001) is not magnified past 2 / min_span; wide ones
    and the round trip are unchanged, and min_span 0 keeps the exact min-max."""
    bounds = {"x": (torch.tensor([0.0, 1.0, 2.0]), torch.tensor([1.0, 1.001, 2.0]))}
    exact = MinMaxNormalize(bounds, ["x"])
    floored = MinMaxNormalize(bounds, ["x"], ["x"], min_span=0.05)
    strayed = torch.tensor([0.5, 1.0005 + 0.002, 2.002])  # 2 mm off the narrow features
    assert exact.normalize("x", strayed)[1] == pytest.approx(4.0, rel=1e-3)
    torch.testing.assert_close(
        floored.normalize("x", strayed), torch.tensor([0.0, 0.08, 0.08]), atol=1e-4, rtol=0
    )
    torch.testing.assert_close(exact.normalize("x", strayed)[0], torch.tensor(0.0))
    top = torch.tensor([1.0, 1.001, 2.0])  # the wide feature's maximum keeps mapping to 1
    torch.testing.assert_close(floored.normalize("x", top)[0], torch.tensor(1.0))
    torch.testing.assert_close(floored.denormalize("x", floored.normalize("x", strayed)), strayed)
    assert exact.normalize("x", strayed)[2] == 0  # zero span: 0 without the floor
    with pytest.raises(ValueError, match="min_span must be >= 0"):
        MinMaxNormalize(bounds, ["x"], min_span=-1.0)


def test_bad_inputs_are_named():
    graph = RobotGraphFeatures(make_robot("panda"), history=2)
    with pytest.raises(ValueError, match=r"must have shape \[\.\.\., 3, 14\]"):
        graph(TensorDict({"observation": {"joint_pos": torch.zeros(2, 14)}}, []))
    with pytest.raises(KeyError, match="no statistics"):
        MinMaxNormalize.from_statistics(
            {"joint_pos": {"min": np.zeros(2), "max": np.ones(2)}}, ["gripper"]
        )
    with pytest.raises(ValueError, match="history must be >= 0"):
        KeyframeHistory(-1, {("observation", "joint_pos"): 1})


def test_instruction_features_in_an_env_and_a_replay_batch():
    """The same transform puts the instruction's feature on every env step (specs included)
    and on every row of a replay batch."""
    feature = torch.linspace(-1, 1, 8)
    env = make_torchrl_env("lift_ball", max_episode_steps=2)
    env.append_transform(InstructionFeatures(feature))
    check_env_specs(env)
    rollout = env.rollout(2, lambda td: td.set("action", reachable_action_flat(td)))
    assert rollout["next", *TEXT_FEATURES_KEY].shape == (2, 8)
    torch.testing.assert_close(rollout[TEXT_FEATURES_KEY][0], feature)
    batch = InstructionFeatures(feature)(TensorDict({}, batch_size=[5]))
    assert batch[TEXT_FEATURES_KEY].shape == (5, 8)
    with pytest.raises(ValueError, match="finite"):
        InstructionFeatures(torch.tensor([1.0, float("nan")]))


def reachable_action_flat(td: TensorDict) -> torch.Tensor:
    pose = td["observation", "tcp_pose"].clone()
    pose[..., 2] -= 0.05
    return torch.cat([pose, torch.ones(*pose.shape[:-1], 1)], -1).flatten(-2)


def test_normalized_env_specs_hold_what_the_env_returns_and_takes():
    """An env with Bounded keys (the gripper observation, the action): with the transform the
    specs are in normalised units, so TorchRL's own check passes and a random action drawn from
    the outer spec reaches the env inside its bounds."""
    env = make_torchrl_env("lift_ball", max_episode_steps=3)
    action_spec = env.full_action_spec["action"]
    low, high = action_spec.space.low, action_spec.space.high
    middle, half = (low + high) / 2, (high - low) / 4  # statistics narrower than the bounds
    normalize = MinMaxNormalize(
        {
            ("observation", "gripper"): (torch.full((2,), 0.2), torch.full((2,), 0.8)),
            "action": (middle - half, middle + half),
        },
        in_keys=[("observation", "gripper")],
        in_keys_inv=["action"],
    )
    normalized = TransformedEnv(env, normalize)
    gripper = normalized.observation_spec["observation", "gripper"]
    torch.testing.assert_close(gripper.space.low, torch.full((2,), -1 - 2 / 3))
    torch.testing.assert_close(gripper.space.high, torch.full((2,), 1 + 2 / 3))
    outer = normalized.full_action_spec["action"]
    torch.testing.assert_close(outer.space.low, torch.full((16,), -2.0))
    torch.testing.assert_close(outer.space.high, torch.full((16,), 2.0))
    check_env_specs(normalized, seed=0)
    step = normalized.rand_step(normalized.reset(seed=0))
    assert env.full_action_spec["action"].is_in(normalize.denormalize("action", step["action"]))


def test_statistics_names_become_the_keys_they_name():
    """A store's "a/b" statistics name is the nested key ("a", "b") under the prefix (a string,
    a tuple, or none), and an unnested name stays a plain string without a prefix."""
    span = {"min": np.zeros(2), "max": np.ones(2)}
    stats = {"joint_pos": span, "rgb/front": span}
    names = ["joint_pos", "rgb/front"]
    under = MinMaxNormalize.from_statistics(stats, names)
    assert under.in_keys == [("observation", "joint_pos"), ("observation", "rgb", "front")]
    bare = MinMaxNormalize.from_statistics(stats, names, prefix=None)
    assert bare.in_keys == ["joint_pos", ("rgb", "front")]
    deeper = MinMaxNormalize.from_statistics(stats, names, prefix=("next", "observation"))
    assert deeper.in_keys == [
        ("next", "observation", "joint_pos"),
        ("next", "observation", "rgb", "front"),
    ]


def test_a_bounded_spec_is_mapped_keeping_its_shape_dtype_and_device():
    """Finite bounds go through the map in the spec's own dtype; a spec with one infinite
    side (or unbounded) is left as it is, whichever side is infinite."""
    normalize = MinMaxNormalize({"x": (torch.zeros(3), torch.full((3,), 4.0))}, ["x"])
    spec = Bounded(low=torch.ones(3), high=torch.full((3,), 3.0), shape=(3,), dtype=torch.float64)
    mapped = normalize.normalized_spec("x", spec)
    assert isinstance(mapped, Bounded)
    assert (mapped.shape, mapped.dtype, mapped.device) == (spec.shape, torch.float64, spec.device)
    torch.testing.assert_close(mapped.space.low, torch.full((3,), -0.5, dtype=torch.float64))
    torch.testing.assert_close(mapped.space.high, torch.full((3,), 0.5, dtype=torch.float64))
    for low, high in ((-float("inf"), 3.0), (1.0, float("inf"))):
        half = Bounded(low=torch.full((3,), low), high=torch.full((3,), high), shape=(3,))
        assert normalize.normalized_spec("x", half) is half


def test_min_span_and_nested_inverse_keys_reach_the_transform():
    """`from_statistics` passes ``min_span`` on, and an inverse key may be nested."""
    stats = {"gripper": {"min": np.zeros(1), "max": np.ones(1)}}
    widened = MinMaxNormalize.from_statistics(stats, ["gripper"], min_span=4.0)
    low, high = widened.bounds(("observation", "gripper"))
    torch.testing.assert_close((low, high), (torch.tensor([-1.5]), torch.tensor([2.5])))
    nested = MinMaxNormalize({("arm", "action"): (torch.zeros(2), torch.full((2,), 2.0))},
                             in_keys_inv=[("arm", "action")])  # fmt: skip
    out = nested.inv(TensorDict({"arm": {"action": torch.tensor([-1.0, 1.0])}}, []))
    torch.testing.assert_close(out["arm", "action"], torch.tensor([0.0, 2.0]))


def test_bounds_the_transform_cannot_use_are_refused_by_key():
    """A key without bounds, bounds of two shapes, or a minimum above its maximum: each is
    refused naming the key; a span at the constant threshold counts as constant."""
    span = (torch.zeros(2), torch.ones(2))
    with pytest.raises(KeyError, match=r"no statistics for \['y'\]; have \['x'\]"):
        MinMaxNormalize({"x": span}, ["y"])
    with pytest.raises(KeyError, match=r"no statistics for \['z'\]"):
        MinMaxNormalize({"x": span}, ["x"], in_keys_inv=["z"])
    with pytest.raises(ValueError, match="bounds of 'x' must be min <= max of one shape"):
        MinMaxNormalize({"x": (torch.zeros(2), torch.ones(3))}, ["x"])
    with pytest.raises(ValueError, match="bounds of 'x' must be min <= max of one shape"):
        MinMaxNormalize({"x": (torch.ones(2), torch.zeros(2))}, ["x"])
    flat = MinMaxNormalize({"x": (torch.zeros(1), torch.full((1,), RANGE_EPS))}, ["x"])
    assert flat.normalize("x", torch.full((1,), RANGE_EPS)).item() == 0.0  # not 1
