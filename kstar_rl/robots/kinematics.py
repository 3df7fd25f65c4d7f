"""`Kinematics`: batched, differentiable forward kinematics of a bimanual robot.

pytorch-kinematics reads the robot's kinematic description (the same file PlaCo loads), so the
policy's kinematic loss, the graph features and the IK all see one geometry. The evaluation
runs on `FlatChain`, the same chain reduced to the frames read here (5-6x faster than
pytorch-kinematics' whole-tree pass at batch 1; docs/performance.md); gradients are autograd's.
A few configurations without gradients (an env step, a keyframe's sampling) run in NumPy.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from kstar_rl.robots.description import BimanualRobot
from kstar_rl.robots.flat_chain import FlatChain
from kstar_rl.robots.kinematics_library import pk

# up to this many configurations without gradients, FK runs in NumPy (`FlatChain.numpy`):
# at batch 1, 30-odd torch operations cost ~5-10 us each, the same NumPy ones ~1-2 us
NUMPY_ROWS = 16


class FKResult(NamedTuple):
    """World-frame kinematics of both arms. Leading dimensions are those of the input."""

    joint_positions: torch.Tensor  # [..., n_joints, 3]: each arm joint's origin
    tcp_positions: torch.Tensor  # [..., 2, 3]: left, right TCP
    tcp_rotations: torch.Tensor  # [..., 2, 3, 3]: TCP frame axes as columns

    def tcp_quaternions(self) -> torch.Tensor:
        """``[..., 2, 4]`` TCP orientations as unit quaternions (w, x, y, z) with w >= 0."""
        quat = pk.matrix_to_quaternion(self.tcp_rotations)
        return torch.where(quat[..., :1] < 0, -quat, quat)


def load_chain(robot: BimanualRobot) -> pk.Chain:
    """The robot's full kinematic chain (arms and fingers) from its description file."""
    text = robot.description_path.read_text()
    if robot.description_format == "urdf":
        return pk.build_chain_from_urdf(text)
    return pk.build_chain_from_mjcf(text)


class Kinematics:
    """Forward kinematics from arm joint angles ``[..., n_joints]`` (``robot.joint_names`` order).

    Args:
        robot: the bimanual robot.
        dtype: ``torch.float32`` or ``torch.float64``.
        device: any torch device.

    Example:
        >>> from kstar_rl.robots import Kinematics, make_robot
        >>> robot = make_robot("panda")
        >>> fk = Kinematics(robot)
        >>> out = fk(torch.as_tensor(robot.home, dtype=torch.float32))
        >>> out.joint_positions.shape, out.tcp_positions.shape
        (torch.Size([14, 3]), torch.Size([2, 3]))
    """

    def __init__(
        self,
        robot: BimanualRobot,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ):
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.robot = robot
        self.dtype = dtype
        self.device = torch.device(device)
        self.chain = load_chain(robot).to(dtype=dtype, device=self.device)
        chain_joints = self.chain.get_joint_parameter_names()
        missing = [j for j in robot.joint_names if j not in chain_joints]
        if missing:
            raise ValueError(f"{robot.description_path.name} lacks joints {missing}")
        frame_of_joint = {}
        for frame in self.chain.get_frame_names(exclude_fixed=False):
            joint = self.chain.find_frame(frame).joint
            frame_of_joint[joint.name] = frame
        joint_frames = [frame_of_joint[j] for j in robot.joint_names]
        tcp_frames = [robot.arms[a].tcp_frame for a in robot.arm_names]
        self.flat = FlatChain(self.chain, list(robot.joint_names), joint_frames + tcp_frames)

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None):
        """A copy on another dtype/device (the chain is not a ``torch.nn.Module``)."""
        return Kinematics(self.robot, dtype or self.dtype, device or self.device)

    def on(self, device: torch.device | str) -> Kinematics:
        """This kinematics on ``device``: itself, or a copy made on first use and kept, so a
        module holding it follows its tensors to a GPU without rebuilding the chain per call."""
        device = torch.device(device)
        if device == self.device or (device.type == self.device.type == "cpu"):
            return self
        copies = self.__dict__.setdefault("_copies", {})
        if device not in copies:
            copies[device] = self.to(device=device)
        return copies[device]

    def __call__(self, joint_angles: torch.Tensor) -> FKResult:
        q = torch.as_tensor(joint_angles, dtype=self.dtype, device=self.device)
        n = self.robot.n_joints
        if q.shape[-1:] != (n,):
            raise ValueError(
                f"joint angles must have shape [..., {n}] for {self.robot.name!r}, "
                f"got {tuple(q.shape)}"
            )
        batch = q.shape[:-1]
        q = q.reshape(-1, n)
        if (
            self.device.type == "cpu"
            and len(q) <= NUMPY_ROWS
            and not q.requires_grad
            and not torch.compiler.is_compiling()  # a compiled graph traces torch alone
        ):
            # an env step's or a keyframe's FK: NumPy through to the outputs
            parts = self._split(self.flat.numpy(q.numpy()), batch, _numpy_permute)
            return FKResult(*(torch.from_numpy(np.ascontiguousarray(p)) for p in parts))
        if torch.is_autocast_enabled(self.device.type):
            # full precision under mixed-precision autocast: millimetres matter here
            with torch.autocast(self.device.type, enabled=False):
                transforms = self.flat(q)
        else:  # entering the context costs more than a level of the chain at batch 1
            transforms = self.flat(q)
        return FKResult(*self._split(transforms, batch, lambda a, *axes: a.permute(axes)))

    def joint_positions_numpy(self, joint_angles: np.ndarray) -> np.ndarray:
        """``[..., n_joints]`` NumPy angles -> ``[..., n_joints, 3]`` world joint positions in
        NumPy: the graph transform's per-step FK, without the TCP outputs or torch tensors."""
        n = self.robot.n_joints
        transforms = self.flat.numpy(joint_angles.reshape(-1, n))
        # the joint frames' translations only: the TCP fields of `_split` are not read here
        return transforms[:n, :, :3, 3].transpose(1, 0, 2).reshape(*joint_angles.shape[:-1], n, 3)

    def _split(self, transforms, batch: tuple, permute) -> tuple:
        """``[joint frames + TCP frames, B, 4, 4]`` -> the `FKResult` fields, torch or NumPy."""
        n = self.robot.n_joints
        joints = permute(transforms[:n, :, :3, 3], 1, 0, 2)
        tcp = permute(transforms[n:], 1, 0, 2, 3)
        return (
            joints.reshape(*batch, n, 3),
            tcp[..., :3, 3].reshape(*batch, 2, 3),
            tcp[..., :3, :3].reshape(*batch, 2, 3, 3),
        )


def _numpy_permute(array: np.ndarray, *axes: int) -> np.ndarray:
    """``torch.Tensor.permute``'s signature for NumPy arrays (`Kinematics._split`)."""
    return array.transpose(axes)
