"""`RobotGraphFeatures`: joint angles of the current and previous keyframes -> graph nodes.

FK (pytorch-kinematics) gives every joint's world position at each of the ``T`` timesteps;
`RobotGraph.node_features` turns them into the spatial-temporal graph's node features. The
adjacency is static and lives with the graph encoder. Works in an env (after
`KeyframeHistory`) and on replay samples alike: it reads ``[..., T, n_joints]``.

Consecutive calls in an env see the history shifted by one keyframe, so the transform carries
the previous call's per-timestep features: when the older ``T - 1`` angles equal the previous
call's newest ``T - 1`` (bit for bit), only the newest timestep goes through FK. Any other
input (a reset row, a replay batch) is computed whole; both give the same features (to float
rounding: FK of one timestep or of T is one batched matmul of another size).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from kstar_rl.keys import GRAPH_NODES, JOINT_POS, OBSERVATION
from kstar_rl.robots import Kinematics, RobotGraph
from kstar_rl.robots.description import BimanualRobot
from kstar_rl.robots.kinematics import NUMPY_ROWS

JOINTS_KEY = (OBSERVATION, JOINT_POS)
GRAPH_NODES_KEY = (OBSERVATION, GRAPH_NODES)


class RobotGraphFeatures(Transform):
    """``[..., T, n_joints]`` joint angles -> ``[..., T*N, D]`` node features.

    Args:
        robot: the bimanual robot.
        history: previous keyframes (T = history + 1), as in `KeyframeHistory`.
        in_key, out_key: where the joint angles are read and the nodes written.
    """

    def __init__(
        self,
        robot: BimanualRobot,
        history: int = 2,
        in_key: NestedKey = JOINTS_KEY,
        out_key: NestedKey = GRAPH_NODES_KEY,
        inter_arm_edges: bool = False,
    ):
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self.robot = robot
        self.graph = RobotGraph(robot, history=history, inter_arm_edges=inter_arm_edges)
        self.kinematics = Kinematics(robot)
        self._carried: tuple | None = None  # ((inference mode, NumPy), angles, features by step)

    @property
    def node_shape(self) -> tuple[int, int]:
        return self.graph.num_nodes, self.graph.feature_dim

    def _apply_transform(self, joint_angles: torch.Tensor) -> torch.Tensor:
        return self.node_features(joint_angles)

    def node_features(self, joint_angles: torch.Tensor) -> torch.Tensor:
        """``[..., T, n_joints]`` joint angles -> ``[..., nodes, features]``: what the transform
        writes, for callers that hold the angles without a TensorDict (the policy itself)."""
        expected = (self.graph.timesteps, self.robot.n_joints)
        if joint_angles.shape[-2:] != expected:
            raise ValueError(
                f"{self.in_keys[0]!r} must have shape [..., {expected[0]}, {expected[1]}] "
                f"(T = history + 1 timesteps of {self.robot.name} joints), "
                f"got {tuple(joint_angles.shape)}"
            )
        kinematics = self.kinematics.on(joint_angles.device)
        # an env's few rows go through NumPy (FK, features and the carry's comparison), whose
        # operations cost ~1 us where torch's cost ~5-10 us; a batch, a GPU or a gradient
        # stays in torch
        in_numpy = (
            joint_angles.device.type == "cpu"
            and not joint_angles.requires_grad
            and joint_angles.numel() <= NUMPY_ROWS * expected[1]  # rows of [..., T]
        )
        angles = joint_angles.numpy() if in_numpy else joint_angles
        key = (torch.is_inference_mode_enabled(), in_numpy, joint_angles.device)
        carried = self._carried
        if carried is not None and self._slid_by_one(carried, key, angles):
            xp = np if in_numpy else torch
            newest = self._features(angles[..., -1:, :], kinematics)
            steps = xp.concatenate([carried[2][..., 1:, :, :], newest], -3)
        else:
            steps = self._features(angles, kinematics)
        if not joint_angles.requires_grad:
            kept = angles.copy() if in_numpy else angles.detach().clone()
            # into __dict__: `nn.Module.__setattr__`'s checks cost ~6 us a call
            self.__dict__["_carried"] = (key, kept, steps if in_numpy else steps.detach())
        nodes = steps.reshape(*steps.shape[:-3], -1, steps.shape[-1])
        nodes = torch.from_numpy(nodes) if in_numpy else nodes
        return nodes.to(joint_angles.dtype)

    def _features(self, angles, kinematics: Kinematics):
        """``[..., t, n_joints]`` angles (NumPy or torch) -> ``[..., t, N, D]`` step features."""
        if isinstance(angles, np.ndarray):
            return self.graph.step_features(kinematics.joint_positions_numpy(angles))
        return self.graph.step_features(kinematics(angles).joint_positions)

    def _slid_by_one(self, carried: tuple, key: tuple, angles) -> bool:
        """Whether ``angles`` is the carried history moved on by one keyframe (bit for bit)."""
        if self.graph.timesteps == 1 or carried[0] != key or carried[1].shape != angles.shape:
            return False
        older, previous = angles[..., :-1, :], carried[1][..., 1:, :]
        if isinstance(angles, np.ndarray):
            return bool((older == previous).all())
        return torch.equal(older, previous)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        spec = observation_spec[self.in_keys[0]]
        batch = spec.shape[:-2]
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*batch, *self.node_shape), dtype=spec.dtype, device=spec.device
        )
        return observation_spec
