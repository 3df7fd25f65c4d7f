"""`KeyframeEnv`: what every keyframe env of the library shares, whatever runs its physics.

The action layout and its validation, the observation space and the observation, ``info``, the
dense recording for demonstrations and the IK posture: `BimanualEnv` (the library's own tasks)
and `GymAlohaEnv` (gym-aloha's) differ only in how a keyframe is executed on whose simulation.
A subclass sets ``task``, ``robot``, ``model``, ``data``, ``controller`` (a `KeyframeController`,
for its state readings), ``cameras`` (a `CameraRig`) and ``_gripper_command``, and implements
``tcp_poses``, ``reset`` and ``step`` (module docstring of `kstar_rl.envs.env` for the keys).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from kstar_rl.envs.cameras import CameraConfig
from kstar_rl.envs.controller import ExecutionReport
from kstar_rl.geometry import as_finite_vector, as_unit_quaternion
from kstar_rl.keys import (
    ACTION,
    ACTION_CLIPPED,
    DEPTH,
    GRIPPER,
    GRIPPER_COMMAND,
    IK_FAILURE,
    JOINT_GOALS,
    JOINT_POS,
    JOINT_VEL,
    KEYFRAME_ENDS,
    OBJECT_STATE,
    PHYSICS_STEPS,
    POINTS,
    RGB,
    SELF_COLLISION,
    SUCCESS,
    TABLE_COLLISION,
    TCP_POSE,
    TIME,
)
from kstar_rl.robots import BimanualRobot

KEYFRAME_ARM_DIM = 8  # xyz, quaternion (w, x, y, z), gripper


def keyframe_action_bounds(robot: BimanualRobot) -> tuple[np.ndarray, np.ndarray]:
    """float64 bounds of a keyframe action: the workspace, unit-box quaternions, grippers."""
    n_arms = len(robot.arm_names)
    ws_lo, ws_hi = robot.workspace
    low = np.tile(np.concatenate([ws_lo, -np.ones(4), [0.0]]), n_arms)
    high = np.tile(np.concatenate([ws_hi, np.ones(4), [1.0]]), n_arms)
    return low, high


def parse_keyframe(robot: BimanualRobot, action) -> tuple[dict, np.ndarray, bool]:
    """Validate a keyframe action -> (arm -> (position, quaternion), openings, clipped)."""
    n_arms = len(robot.arm_names)
    a = as_finite_vector(action, KEYFRAME_ARM_DIM * n_arms, ACTION)
    lo, hi = robot.workspace
    targets, openings, clipped = {}, np.zeros(n_arms), False
    for k, arm in enumerate(robot.arm_names):
        part = a[KEYFRAME_ARM_DIM * k : KEYFRAME_ARM_DIM * (k + 1)]
        position = np.clip(part[:3], lo, hi)
        clipped |= bool(np.any(position != part[:3]))
        quaternion = as_unit_quaternion(part[3:7], f"{arm} keyframe quaternion")
        targets[arm] = (position, quaternion)
        openings[k] = 1.0 if part[7] >= 0.5 else 0.0
    return targets, openings, clipped


def observation_space(robot: BimanualRobot, n_objects: int, cameras: CameraConfig) -> spaces.Dict:
    """The observation space every keyframe env of the library shares (module docstring)."""
    n, n_arms = robot.n_joints, len(robot.arm_names)

    def box(shape, low=-np.inf, high=np.inf, dtype=np.float32):
        return spaces.Box(low, high, shape, dtype=dtype)

    fields = {
        JOINT_POS: box((n,)),
        JOINT_VEL: box((n,)),
        GRIPPER: box((n_arms,), 0.0, 1.0),
        TCP_POSE: box((n_arms, 7)),
        OBJECT_STATE: box((n_objects, 7)),
    }
    if cameras.names:
        h, w = cameras.height, cameras.width
        shapes = {
            RGB: ((h, w, 3), 0, 255, np.uint8),
            DEPTH: ((h, w), 0.0, np.inf, np.float32),
            POINTS: ((h, w, 3), -np.inf, np.inf, np.float32),
        }
        for modality in cameras.modalities:
            shape, low, high, dtype = shapes[modality]
            fields[modality] = spaces.Dict(
                {name: box(shape, low, high, dtype) for name in cameras.names}
            )
    return spaces.Dict(fields)


def sign_toward(quaternions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``[n, 4]`` quaternions with each sign flipped where needed so that q . reference >= 0
    (see `BimanualEnv.tcp_poses`)."""
    out = np.array(quaternions, dtype=np.float64)
    out[np.sum(out * reference, axis=1) < 0] *= -1
    return out


class KeyframeEnv(gym.Env):
    """Base of the library's keyframe envs (module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 50}
    # camera name -> the model's own camera of that role (none: the scene has the six names)
    model_cameras: ClassVar[dict[str, str]] = {}

    def set_ik_posture(self, joints: np.ndarray | None) -> None:
        """Seed (and softly pull) the IK of later keyframe steps toward ``joints``
        [n_joints]; ``None`` (the default, also after reset) seeds from the current joints.

        A policy that predicts joint angles (KStar's joint head) or a planner passes them here.
        """
        if joints is not None:
            joints = as_finite_vector(joints, self.robot.n_joints, "IK posture")
        self.ik_posture = joints

    def parse_keyframe(self, action) -> tuple[dict, np.ndarray, bool]:
        """Validate a keyframe action -> (arm -> (position, quaternion), openings, clipped)."""
        return parse_keyframe(self.robot, action)

    def tcp_poses(self) -> np.ndarray:
        """[2, 7] TCP position and (w, x, y, z) quaternion per arm."""
        raise NotImplementedError

    def _start_episode(self) -> tuple[dict, dict]:
        """After a reset's physics: clear the IK posture and the recording, record the first
        frame, and return reset's (observation, info)."""
        self.ik_posture = None
        self.trajectory, self.keyframe_ends, self.joint_goals = [], [], []
        if self.record:
            self._record_frame()
        report = ExecutionReport(ik_failure=np.zeros(len(self.robot.arm_names), dtype=bool))
        return self._observation(), self._info(report, False, False)

    def _observation(self) -> dict:
        c, f32 = self.controller, np.float32
        obs = {
            JOINT_POS: self.data.qpos[c.qpos_rows].astype(f32),
            JOINT_VEL: self.data.qvel[c.qvel_rows].astype(f32),
            GRIPPER: c.gripper_openings().astype(f32),
            TCP_POSE: self.tcp_poses().astype(f32),
            OBJECT_STATE: self.task.object_state(self.data).astype(f32),
        }
        obs.update(self.cameras.render(self.data))
        return obs

    def _info(self, report: ExecutionReport, success: bool, clipped: bool) -> dict:
        return {
            SUCCESS: np.bool_(success),
            IK_FAILURE: report.ik_failure.astype(bool),
            SELF_COLLISION: np.bool_(report.self_collision),
            TABLE_COLLISION: np.bool_(report.table_collision),
            PHYSICS_STEPS: np.int64(report.physics_steps),
            ACTION_CLIPPED: np.bool_(clipped),
        }

    # -- per control step ------------------------------------------------------------------
    def add_control_step_hook(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` after every control step (50 Hz), e.g. to film the motion between
        keyframes (`FilmEpisodes`)."""
        self.__dict__.setdefault("_control_step_hooks", []).append(hook)

    def _after_control_step(self) -> None:
        if self.record:
            self._record_frame()
        for hook in self.__dict__.get("_control_step_hooks", ()):
            hook()

    # -- dense recording -------------------------------------------------------------------
    def _record_frame(self) -> None:
        c = self.controller
        frame = {
            TIME: np.float64(self.data.time),
            JOINT_POS: c.joint_positions(),
            JOINT_VEL: c.joint_velocities(),
            GRIPPER: c.gripper_openings(),
            GRIPPER_COMMAND: np.array(self._gripper_command, dtype=np.float64),
            TCP_POSE: self.tcp_poses(),
            OBJECT_STATE: self.task.object_state(self.data),
        }
        for modality, images in self.cameras.render(self.data).items():
            for name, image in images.items():
                frame[f"{modality}/{name}"] = image
        self.trajectory.append(frame)

    def _record_step(self, report: ExecutionReport) -> None:
        """After a step: mark where it ended and keep the joints it drove toward."""
        if self.record:
            self.keyframe_ends.append(len(self.trajectory) - 1)
            self.joint_goals.append(report.joint_goal)

    def dense_trajectory(self) -> dict[str, np.ndarray]:
        """The recorded control-step frames stacked per key, plus ``keyframe_ends`` and
        ``joint_goals`` (``[steps, n_joints]``: each step's IK solution)."""
        if not self.trajectory:
            raise RuntimeError("nothing recorded: create the env with record=True and reset it")
        out = {k: np.stack([f[k] for f in self.trajectory]) for k in self.trajectory[0]}
        out[KEYFRAME_ENDS] = np.array(self.keyframe_ends, dtype=np.int64)
        if all(goal is not None for goal in self.joint_goals):  # an env may report none
            n = self.robot.n_joints
            out[JOINT_GOALS] = np.array(self.joint_goals, dtype=np.float64).reshape(-1, n)
        return out
