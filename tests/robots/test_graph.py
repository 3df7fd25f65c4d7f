import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from kstar_rl.robots import Kinematics, RobotGraph

# (nodes per step, spatial edges per step, feature dim) from docs/method.md §3
COUNTS = {"panda": (14, 12, 19), "aloha": (12, 10, 17)}


def test_counts_for_default_history(robot):
    n, e, d = COUNTS[robot.name]
    graph = RobotGraph(robot)
    assert graph.timesteps == 3
    assert graph.num_nodes == 3 * n
    assert graph.num_spatial_edges == 3 * e
    assert graph.num_temporal_edges == 2 * n
    assert graph.feature_dim == d
    assert graph.edge_index().shape == (2, 2 * (3 * e + 2 * n))


@pytest.mark.parametrize("history", [0, 1, 2, 4])
def test_counts_scale_with_history(panda, history):
    graph = RobotGraph(panda, history=history)
    t = history + 1
    assert graph.num_nodes == 14 * t
    assert graph.num_spatial_edges == 12 * t
    assert graph.num_temporal_edges == 14 * history


def test_edges_join_consecutive_joints_of_one_arm(robot):
    graph = RobotGraph(robot, history=0)
    per_arm = robot.n_joints // 2
    expected = {
        (i, i + 1) for arm in range(2) for i in range(arm * per_arm, (arm + 1) * per_arm - 1)
    }
    assert {tuple(e) for e in graph.step_edges.tolist()} == expected


def test_inter_arm_edges_are_optional(panda):
    assert RobotGraph(panda, history=0).num_spatial_edges == 12
    graph = RobotGraph(panda, history=0, inter_arm_edges=True)
    assert graph.num_spatial_edges == 12 + 7
    assert (0, 7) in {tuple(e) for e in graph.step_edges.tolist()}


def test_adjacency_symmetric_and_normalised(robot):
    graph = RobotGraph(robot)
    raw = graph.adjacency(normalized=False, self_loops=False)
    assert torch.equal(raw, raw.T)
    assert raw.sum() == 2 * len(graph.edges)
    assert torch.all(raw.diagonal() == 0)
    norm = graph.adjacency()
    assert torch.allclose(norm, norm.T)
    # D^-1/2 (A + I) D^-1/2 has spectral radius 1 (eigenvector D^1/2 1)
    assert torch.linalg.eigvalsh(norm.double()).max() == pytest.approx(1.0, abs=1e-6)
    # an end joint at the middle timestep: itself, its arm neighbour, two temporal neighbours
    n = graph.nodes_per_step
    degree = graph.adjacency(normalized=False).sum(-1)
    assert degree[n] == 4
    for loops in (False, True):  # every form in the dtype asked for
        assert graph.adjacency(False, loops, dtype=torch.float64).dtype == torch.float64
    # normalised without self loops, where an end joint of a one-step graph has degree 1
    single = RobotGraph(robot, history=0)
    raw = single.adjacency(normalized=False, self_loops=False)
    degree = raw.sum(-1).clamp(min=1)
    assert degree.min() == 1
    expected = raw / (degree[:, None] * degree[None, :]).sqrt()
    torch.testing.assert_close(single.adjacency(normalized=True, self_loops=False), expected)


def test_temporal_edges_join_same_joint(panda):
    graph = RobotGraph(panda)
    a, b = graph.temporal_edges.T
    assert torch.equal(b - a, torch.full_like(a, 14))


def test_node_features_hand_checked(panda):
    """Two timesteps of made-up positions, features worked out by hand."""
    graph = RobotGraph(panda, history=1)
    lo, hi = panda.workspace
    positions = torch.zeros(2, 14, 3)
    positions[:] = torch.as_tensor(lo, dtype=torch.float32)  # every joint at the lower corner
    positions[1, 3] = torch.as_tensor(hi, dtype=torch.float32)  # one joint at the upper corner
    features = graph.node_features(positions)
    assert features.shape == (28, 19)
    assert torch.allclose(features[0, :3], -torch.ones(3))
    assert torch.allclose(features[14 + 3, :3], torch.ones(3))
    diagonal = float(torch.linalg.norm(torch.as_tensor(hi - lo)))
    dist_t1 = features[14:, 3:17]
    assert dist_t1[3, 3] == 0
    assert dist_t1[0, 3] == pytest.approx(diagonal)
    assert dist_t1[3, 0] == pytest.approx(diagonal)
    assert dist_t1[0, 1] == 0
    assert torch.equal(features[:7, 17:], torch.tensor([[1.0, 0.0]]).expand(7, 2))
    assert torch.equal(features[7:14, 17:], torch.tensor([[0.0, 1.0]]).expand(7, 2))


def test_features_from_fk_batched_and_differentiable(robot):
    graph = RobotGraph(robot)
    fk = Kinematics(robot)
    q = torch.as_tensor(robot.home, dtype=torch.float32).expand(4, 3, -1).clone()
    q = q + 0.1 * torch.randn_like(q)
    q.requires_grad_()
    features = graph.features_from_joint_angles(q, fk)
    assert features.shape == (4, graph.num_nodes, graph.feature_dim)
    features.square().sum().backward()
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    # distances are symmetric per timestep
    n = graph.nodes_per_step
    dist = features[..., 3 : 3 + n].reshape(4, 3, n, n)
    assert torch.allclose(dist, dist.transpose(-1, -2), atol=1e-6)


def test_bad_inputs(panda):
    with pytest.raises(ValueError, match="history"):
        RobotGraph(panda, history=-1)
    with pytest.raises(ValueError, match="joint positions must have shape"):
        RobotGraph(panda).node_features(torch.zeros(2, 14, 3))


@given(
    shift=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=25, deadline=None)
def test_distances_invariant_to_translation(panda, shift, seed):
    """Moving every joint by the same vector changes positions, never distances or arm labels."""
    graph = RobotGraph(panda, history=1)
    positions = torch.rand(
        2, 14, 3, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )
    moved = positions + torch.tensor(shift, dtype=torch.float64)
    a, b = graph.node_features(positions), graph.node_features(moved)
    assert torch.allclose(a[:, 3:], b[:, 3:], atol=1e-9)
    lo, hi = torch.as_tensor(panda.workspace)
    assert torch.allclose(
        b[:, :3] - a[:, :3], 2 * torch.tensor(shift, dtype=torch.float64) / (hi - lo)
    )


def test_numpy_step_features_keep_their_dtype_and_match_torch(panda):
    """The NumPy path (an env's few rows) returns the positions' own dtype, with the torch
    path's values."""
    graph = RobotGraph(panda, history=1)
    positions = np.random.default_rng(0).uniform(-0.5, 0.5, (2, 2, 14, 3))
    for dtype in (np.float32, np.float64):
        features = graph.step_features(positions.astype(dtype))
        assert features.dtype == dtype
        expected = graph.step_features(torch.from_numpy(positions.astype(dtype))).numpy()
        np.testing.assert_allclose(features, expected, rtol=1e-5, atol=1e-6)


def test_positions_map_to_the_unit_cube_of_each_robots_workspace(robot):
    """The workspace's corners are -1 and +1 and its centre 0 for both robots (the Panda's
    workspace spans 1 m per axis, ALOHA's does not, so the scale is checked too)."""
    graph = RobotGraph(robot, history=0)
    lo, hi = (torch.as_tensor(x, dtype=torch.float32) for x in robot.workspace)
    n = graph.nodes_per_step
    for corner, expected in ((lo, -1.0), (hi, 1.0), ((lo + hi) / 2, 0.0)):
        features = graph.node_features(corner.expand(1, n, 3))
        torch.testing.assert_close(features[:, :3], torch.full((n, 3), expected), atol=1e-6, rtol=0)


def test_the_graphs_public_structure(robot):
    """Every edge joins two existing nodes, a one-step graph has no temporal edge (an empty
    [0, 2] list), each joint names its arm, and the flags and robot are kept."""
    graph = RobotGraph(robot, history=2, inter_arm_edges=True)
    for edges in (graph.spatial_edges, graph.temporal_edges, graph.edges):
        assert edges.shape[-1] == 2 and edges.min() >= 0 and edges.max() < graph.num_nodes
    assert RobotGraph(robot, history=0).temporal_edges.shape == (0, 2)
    first = robot.arm_slice(robot.arm_names[0])
    assert graph.arm_of_joint.tolist() == [
        0 if first.start <= j < first.stop else 1 for j in range(robot.n_joints)
    ]
    assert graph.inter_arm_edges is True and graph.robot is robot
    assert repr(graph).startswith(f"RobotGraph({robot.name!r}, T=3")
