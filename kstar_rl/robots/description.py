"""`BimanualRobot`: what the rest of the library needs to know about a two-arm robot.

A description is derived from the robot's own files: the arm and gripper joints, limits, the
kinematic tree and the home posture are read from the compiled MuJoCo model and the description
files, never typed in. Robot-specific modules (``panda.py``, ``aloha.py``) only say where the
files are, where the bases stand and which frame is the tool centre point (TCP).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from kstar_rl.robots.constants import ARMS, BasePose


@dataclass(frozen=True)
class Arm:
    """One arm of a bimanual robot, with names as they appear in every description file."""

    name: str
    joint_names: tuple[str, ...]
    gripper_joint_names: tuple[str, ...]
    tcp_frame: str
    root_body: str
    base_pose: BasePose


class BimanualRobot:
    """A two-arm robot: joints, limits, home, TCP frames, grippers, MuJoCo spec, descriptions.

    Args:
        name: registry name (``"panda"``, ``"aloha"``).
        build_spec: returns a fresh ``mujoco.MjSpec`` of the two arms alone, with position
            actuators on every arm and gripper joint and a site ``<arm>_tcp`` at each TCP.
        arm_roots: per arm, the MuJoCo body at the root of that arm's subtree.
        tcp_frames: per arm, the TCP frame name (a body in MuJoCo, a link/body in the
            kinematic description).
        base_poses: per arm, the base pose in the world frame.
        home: joint name -> home angle for the arm joints.
        description_path: the kinematic description loaded by PlaCo and pytorch-kinematics.
        description_format: ``"urdf"`` or ``"mjcf"``.
        workspace: ``[2, 3]`` lower/upper world bounds used to normalise and validate positions.
        tcp_axes: (approach, finger travel) axis indices of the TCP frame: the Panda hand
            approaches along z with fingers along y, the ViperX gripper along x with fingers
            along y.
    """

    def __init__(
        self,
        name: str,
        build_spec: Callable[[], mujoco.MjSpec],
        arm_roots: Mapping[str, str],
        tcp_frames: Mapping[str, str],
        base_poses: Mapping[str, BasePose],
        home: Mapping[str, float],
        description_path: Path,
        description_format: str,
        workspace: np.ndarray,
        tcp_axes: tuple[int, int] = (2, 1),
    ):
        if description_format not in ("urdf", "mjcf"):
            raise ValueError(
                f"description_format must be 'urdf' or 'mjcf', got {description_format!r}"
            )
        self.name = name
        self._build_spec = build_spec
        self.description_path = Path(description_path)
        self.description_format = description_format
        self.workspace = np.asarray(workspace, dtype=np.float64).reshape(2, 3)
        self.tcp_axes = tuple(tcp_axes)
        model = self.model
        self.arms: dict[str, Arm] = {}
        for arm in ARMS:
            joints, grippers = joints_under(model, arm_roots[arm])
            self.arms[arm] = Arm(
                arm, joints, grippers, tcp_frames[arm], arm_roots[arm], base_poses[arm]
            )
        missing = [j for j in self.joint_names if j not in home]
        if missing:
            raise ValueError(f"home posture of {name!r} lacks joints {missing}")
        self.home = np.array([home[j] for j in self.joint_names], dtype=np.float64)
        lo, hi = self.joint_limits.T
        if np.any(self.home < lo) or np.any(self.home > hi):
            raise ValueError(f"home posture of {name!r} lies outside the joint limits")

    # -- names and sizes -------------------------------------------------------------------
    @property
    def arm_names(self) -> tuple[str, ...]:
        return tuple(self.arms)

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        """All arm joints (grippers excluded), left arm first, each arm from base to wrist."""
        return tuple(j for arm in self.arms.values() for j in arm.joint_names)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def arm_slice(self, arm: str) -> slice:
        """Where ``arm``'s joints sit in a ``[..., n_joints]`` vector."""
        start = 0
        for a in self.arms.values():
            if a.name == arm:
                return slice(start, start + len(a.joint_names))
            start += len(a.joint_names)
        raise KeyError(f"unknown arm {arm!r}; expected one of {self.arm_names}")

    # -- limits and grippers ---------------------------------------------------------------
    @cached_property
    def joint_limits(self) -> np.ndarray:
        """``[n_joints, 2]`` lower/upper limits (rad) from the description."""
        return self._ranges(self.joint_names)

    def gripper_range(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """(closed, open) positions of ``arm``'s gripper joints.

        Open is the end of each finger's range farthest from zero (fingers spread outward),
        which holds for the Panda's and the ViperX's slide joints alike.
        """
        return self._gripper_ranges[arm]

    @cached_property
    def _gripper_ranges(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        out = {}
        for arm in self.arm_names:
            ranges = self._ranges(self.arms[arm].gripper_joint_names)
            open_is_hi = np.abs(ranges[:, 1]) >= np.abs(ranges[:, 0])
            opened = np.where(open_is_hi, ranges[:, 1], ranges[:, 0])
            closed = np.where(open_is_hi, ranges[:, 0], ranges[:, 1])
            out[arm] = (closed, opened)
        return out

    def gripper_positions(self, arm: str, opening: float) -> np.ndarray:
        """Finger joint positions for an opening fraction in [0, 1] (0 closed, 1 open)."""
        if not 0.0 <= float(opening) <= 1.0:
            raise ValueError(f"gripper opening must be in [0, 1], got {opening!r}")
        closed, opened = self.gripper_range(arm)
        return closed + float(opening) * (opened - closed)

    def _ranges(self, names: tuple[str, ...]) -> np.ndarray:
        model = self.model
        return np.array([model.joint(n).range for n in names], dtype=np.float64)

    # -- MuJoCo ----------------------------------------------------------------------------
    def build_spec(self) -> mujoco.MjSpec:
        """A fresh, editable MjSpec of the robots alone; scenes add their objects to it."""
        return self._build_spec()

    @cached_property
    def model(self) -> mujoco.MjModel:
        """The compiled model of the robots alone (shared; do not edit, build a spec instead)."""
        return self._build_spec().compile()

    def home_qpos(self, model: mujoco.MjModel | None = None) -> np.ndarray:
        """``qpos`` of ``model`` (default: the robots alone) with arms at home, grippers open."""
        model = self.model if model is None else model
        qpos = model.qpos0.copy()
        for name, value in zip(self.joint_names, self.home, strict=True):
            qpos[model.joint(name).qposadr[0]] = value
        for arm in self.arm_names:
            for name, value in zip(
                self.arms[arm].gripper_joint_names, self.gripper_positions(arm, 1.0), strict=True
            ):
                qpos[model.joint(name).qposadr[0]] = value
        return qpos

    def __repr__(self) -> str:
        return (
            f"BimanualRobot({self.name!r}, joints={self.n_joints}, "
            f"tcp={[a.tcp_frame for a in self.arms.values()]}, "
            f"description={self.description_path.name})"
        )


def joints_under(model: mujoco.MjModel, root_body: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Hinge joints (the arm) and slide joints (the fingers) in the subtree of ``root_body``."""
    root = model.body(root_body).id
    arm, fingers = [], []
    for j in range(model.njnt):
        body = model.jnt_bodyid[j]
        while body not in (root, 0):
            body = model.body_parentid[body]
        if body != root:
            continue
        kind = model.jnt_type[j]
        if kind == mujoco.mjtJoint.mjJNT_HINGE:
            arm.append(model.joint(j).name)
        elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
            fingers.append(model.joint(j).name)
        else:
            raise ValueError(f"unexpected joint type {kind} for {model.joint(j).name!r}")
    if not arm:
        raise ValueError(f"no hinge joints under body {root_body!r}")
    return tuple(arm), tuple(fingers)


def add_position_actuator(
    spec: mujoco.MjSpec, joint: str, kp: float, kv: float, ctrlrange, forcerange=None
) -> None:
    """A position servo on ``joint`` with control limited to the joint's range."""
    act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_position(kp=kp, kv=kv)
    act.ctrllimited = True
    act.ctrlrange = np.asarray(ctrlrange, dtype=np.float64)
    if forcerange is not None:
        act.forcelimited = True
        act.forcerange = np.asarray(forcerange, dtype=np.float64)


def add_tcp_site(spec: mujoco.MjSpec, arm: str, tcp_body: str) -> None:
    """A small site named ``<arm>_tcp`` at the TCP body, for scenes and sensors."""
    spec.body(tcp_body).add_site(
        name=f"{arm}_tcp", size=[0.005, 0.005, 0.005], rgba=[1, 0, 0, 0.5], group=4
    )
