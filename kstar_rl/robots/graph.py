"""`RobotGraph`: the spatial and spatial-temporal graph of a bimanual robot's joints (method §3).

Nodes are arm joints; spatial edges join each joint to the nearest joint above it in the
kinematic tree (so, consecutive joints of one arm), read from the robot's compiled model. The
spatial-temporal graph stacks ``T = history + 1`` copies (oldest first: node ``t * N + i`` is
joint ``i`` at timestep ``t``) and joins the same joint at consecutive timesteps.

Node features, computed batched from forward-kinematics joint positions:
``[workspace-normalised position (3) | distance to every joint of the same timestep (N) |
arm one-hot (2)]`` -> ``3 + N + 2`` (19 for the Panda pair, 17 for ALOHA).
"""

from __future__ import annotations

import numpy as np
import torch

from kstar_rl.robots.description import BimanualRobot
from kstar_rl.robots.kinematics import Kinematics


def _tree_edges(robot: BimanualRobot) -> list[tuple[int, int]]:
    """(parent joint, child joint) index pairs from the model's body tree."""
    model = robot.model
    index = {name: i for i, name in enumerate(robot.joint_names)}
    joint_of_body = {int(model.joint(name).bodyid[0]): i for name, i in index.items()}
    edges = []
    for name, child in index.items():
        body = int(model.body_parentid[model.joint(name).bodyid[0]])
        while body != 0 and body not in joint_of_body:
            body = int(model.body_parentid[body])
        if body != 0:
            edges.append((joint_of_body[body], child))
    return edges


class RobotGraph:
    """Spatial-temporal joint graph of a bimanual robot.

    Args:
        robot: the bimanual robot.
        history: number of previous timesteps (``T = history + 1``; method default 2).
        inter_arm_edges: also join corresponding joints (same index) of the two arms at each
            timestep. Off by default (method §3).

    Example:
        >>> from kstar_rl.robots import RobotGraph, make_robot
        >>> graph = RobotGraph(make_robot("panda"))
        >>> graph.num_nodes, graph.num_spatial_edges, graph.num_temporal_edges, graph.feature_dim
        (42, 36, 28, 19)
    """

    def __init__(self, robot: BimanualRobot, history: int = 2, inter_arm_edges: bool = False):
        if int(history) != history or history < 0:
            raise ValueError(f"history must be a non-negative integer, got {history!r}")
        self.robot = robot
        self.history = int(history)
        self.timesteps = self.history + 1
        self.nodes_per_step = robot.n_joints
        self.inter_arm_edges = inter_arm_edges
        spatial = _tree_edges(robot)
        if inter_arm_edges:
            left, right = (robot.arm_slice(a) for a in robot.arm_names)
            spatial += list(
                zip(range(left.start, left.stop), range(right.start, right.stop), strict=True)
            )
        self.step_edges = torch.tensor(spatial, dtype=torch.long).reshape(-1, 2)
        n, t = self.nodes_per_step, self.timesteps
        offsets = torch.arange(t).repeat_interleave(len(spatial)) * n
        self.spatial_edges = self.step_edges.repeat(t, 1) + offsets[:, None]
        joints = torch.arange(n)
        self.temporal_edges = (
            torch.cat(
                [torch.stack([joints + k * n, joints + (k + 1) * n], dim=1) for k in range(t - 1)]
            )
            if t > 1
            else torch.empty(0, 2, dtype=torch.long)
        )
        arm_of_joint = torch.zeros(n, dtype=torch.long)
        arm_of_joint[robot.arm_slice(robot.arm_names[1])] = 1
        self.arm_of_joint = arm_of_joint
        self._arm_one_hot = torch.nn.functional.one_hot(arm_of_joint, 2).float()
        self._workspace = torch.as_tensor(robot.workspace, dtype=torch.float32)
        lo, hi = self._workspace.double()
        self._to_unit = torch.stack([2 / (hi - lo), -2 * lo / (hi - lo) - 1]).float()
        self._numpy_constants: dict[np.dtype, tuple[np.ndarray, ...]] = {}

    # -- structure -------------------------------------------------------------------------
    @property
    def num_nodes(self) -> int:
        return self.timesteps * self.nodes_per_step

    @property
    def num_spatial_edges(self) -> int:
        return len(self.spatial_edges)

    @property
    def num_temporal_edges(self) -> int:
        return len(self.temporal_edges)

    @property
    def edges(self) -> torch.Tensor:
        """``[E, 2]`` undirected edges: spatial ones (timestep by timestep), then temporal."""
        return torch.cat([self.spatial_edges, self.temporal_edges])

    def edge_index(self) -> torch.Tensor:
        """``[2, 2E]`` edges in both directions (torch_geometric's ``edge_index`` layout)."""
        e = self.edges
        return torch.cat([e, e.flip(1)]).T.contiguous()

    def adjacency(
        self, normalized: bool = True, self_loops: bool = True, dtype: torch.dtype = torch.float32
    ) -> torch.Tensor:
        """Dense symmetric ``[T*N, T*N]`` adjacency.

        ``normalized`` gives GCN's ``D^-1/2 (A + I) D^-1/2`` (with ``self_loops``); otherwise the
        0/1 matrix (plus the identity if ``self_loops``). torch_geometric's ``DenseGCNConv``
        expects the raw 0/1 matrix and normalises itself.
        """
        adj = torch.zeros(self.num_nodes, self.num_nodes, dtype=dtype)
        e = self.edges
        adj[e[:, 0], e[:, 1]] = 1
        adj[e[:, 1], e[:, 0]] = 1
        if self_loops:
            adj = adj + torch.eye(self.num_nodes, dtype=dtype)
        if normalized:
            d = adj.sum(-1).clamp(min=1).rsqrt()
            adj = d[:, None] * adj * d[None, :]
        return adj

    # -- features --------------------------------------------------------------------------
    @property
    def feature_dim(self) -> int:
        return 3 + self.nodes_per_step + 2

    def node_features(self, joint_positions: torch.Tensor) -> torch.Tensor:
        """``[..., T, N, 3]`` world joint positions -> ``[..., T*N, feature_dim]`` features."""
        p = joint_positions
        expected = (self.timesteps, self.nodes_per_step, 3)
        if p.shape[-3:] != expected:
            raise ValueError(
                f"joint positions must have shape [..., {expected}], got {tuple(p.shape)}"
            )
        return self.step_features(p).flatten(-3, -2)

    def step_features(self, joint_positions):
        """``[..., t, N, 3]`` positions at any ``t`` timesteps -> ``[..., t, N, feature_dim]``:
        the features of each timestep depend on that timestep alone, so a history can carry
        them from one step to the next (`RobotGraphFeatures`). Torch tensors (differentiable)
        or NumPy arrays (an env's few rows: a torch operation's fixed cost dominates there)."""
        p = joint_positions
        if isinstance(p, np.ndarray):
            return self._numpy_step_features(p)
        (scale, offset), one_hot = self._to_unit.to(p), self._arm_one_hot.to(p)
        normalised = p * scale + offset  # 2 (p - lo) / (hi - lo) - 1 as one multiply-add
        diff = p[..., :, None, :] - p[..., None, :, :]  # [..., T, N, N, 3]
        # sqrt with a zero-safe gradient on the diagonal (a joint's distance to itself).
        squared = (diff * diff).sum(-1)
        distances = torch.where(squared > 0, squared.clip(min=1e-20).sqrt(), 0.0)
        one_hot = one_hot.broadcast_to((*p.shape[:-1], 2))
        return torch.cat([normalised, distances, one_hot], -1)

    def _numpy_step_features(self, p: np.ndarray) -> np.ndarray:
        """`step_features` in NumPy, written into one array: no gradient to guard, so no
        zero-safe sqrt, and no broadcast or concatenation of the parts (an env step's call)."""
        scale, offset, one_hot = self._constants_for(p.dtype)
        n = p.shape[-2]
        out = np.empty((*p.shape[:-1], self.feature_dim), p.dtype)  # position, distances, arm
        out[..., :3] = p * scale + offset
        diff = p[..., :, None, :] - p[..., None, :, :]
        np.sqrt((diff * diff).sum(-1), out=out[..., 3 : 3 + n])
        out[..., 3 + n :] = one_hot
        return out

    def _constants_for(self, dtype: np.dtype) -> tuple[np.ndarray, ...]:
        """The NumPy scale, offset and arm one-hot in ``dtype``, converted once per dtype."""
        constants = self._numpy_constants.get(dtype)
        if constants is None:
            tensors = (*self._to_unit, self._arm_one_hot)
            constants = tuple(t.numpy().astype(dtype) for t in tensors)
            self._numpy_constants[dtype] = constants
        return constants

    def features_from_joint_angles(
        self, joint_angles: torch.Tensor, kinematics: Kinematics
    ) -> torch.Tensor:
        """``[..., T, n_joints]`` joint angles -> ``[..., T*N, feature_dim]`` via FK."""
        return self.node_features(kinematics(joint_angles).joint_positions)

    def __repr__(self) -> str:
        return (
            f"RobotGraph({self.robot.name!r}, T={self.timesteps}, nodes={self.num_nodes}, "
            f"spatial_edges={self.num_spatial_edges}, temporal_edges={self.num_temporal_edges}, "
            f"feature_dim={self.feature_dim})"
        )
