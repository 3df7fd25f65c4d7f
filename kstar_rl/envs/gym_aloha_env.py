"""`GymAlohaEnv`: gym-aloha's own envs behind the library's keyframe interface.

gym-aloha (``gym_aloha/AlohaTransferCube-v0``, ``gym_aloha/AlohaInsertion-v0``) acts in joint
positions: 14 numbers (6 joints and a normalised gripper per arm) at 50 Hz, 300 control steps
an episode. This env takes the library's keyframe action (two TCP poses and gripper states,
`BimanualEnv`'s layout) and executes it on gym-aloha's env: PlaCo IK on the library's ALOHA
(built from gym-aloha's MJCF, so the same kinematics), a minimum-jerk joint motion sampled at
gym-aloha's 50 Hz control rate and sent one control step at a time through gym-aloha's
``step``, then the gripper command, then a short settle. Observations, ``info`` and the dense
recording have `BimanualEnv`'s keys, so collection, the store, the policy and evaluation run on
it unchanged.

What stays gym-aloha's: its env class, the model, reset and object placement from the seed,
the physics, the action mapping (``before_step``), the reward and the success rule
(``reward == 4``), and the 300-step limit (its ``TimeLimit``). What is replaced, and why: its
observation, which renders three 640x480 cameras every control step (0.2 s a step, a minute
an episode). Its task's ``get_observation`` is swapped, on this env's instance only, for one
that reads the joints and renders nothing; the library's renderer then draws the cameras the
policy asks for, at the policy's size, from the same physics state. Camera names are the
library's; each maps to gym-aloha's camera of that role (``overhead`` is its ``top``).

A keyframe step ends early when gym-aloha reports success or its time limit; ``info`` adds
``task_stage``, the highest gym-aloha reward (0-4) reached so far in the episode.
"""

from __future__ import annotations

import collections
import types
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
import torch

from kstar_rl.envs.cameras import CameraConfig, CameraRig
from kstar_rl.envs.controller import (
    ControllerConfig,
    ExecutionReport,
    KeyframeController,
    minimum_jerk,
)
from kstar_rl.envs.keyframe_env import (
    KeyframeEnv,
    keyframe_action_bounds,
    observation_space,
    sign_toward,
)
from kstar_rl.envs.tasks import make_task
from kstar_rl.envs.tasks.gym_aloha import GymAlohaTask
from kstar_rl.keys import (
    RGB,
    TASK_STAGE,
)
from kstar_rl.robots import IKConfig, make_robot
from kstar_rl.robots.aloha import ARM_ROOTS, tcp_offsets

# the library's camera roles -> gym-aloha's cameras
GYM_ALOHA_CAMERAS = {
    "front": "angle",
    "overhead": "top",
    "left_shoulder": "left_pillar",
    "right_shoulder": "right_pillar",
    "left_wrist": "left_wrist",
    "right_wrist": "right_wrist",
}

# Keyframe timing within gym-aloha's 6 s episodes (300 steps at 50 Hz): faster motions and
# shorter gripper and settle phases than the library's own tasks use.
GYM_ALOHA_CONTROLLER = ControllerConfig(
    control_dt=0.02,
    max_joint_speed=2.5,
    max_tcp_speed=0.4,
    min_motion_time=0.2,
    max_motion_time=2.0,
    gripper_time=0.3,
    settle_time=0.06,
    ik=IKConfig(restarts=20),
)

INTEGRAL_GAIN = 0.3  # per control step, of the joint error
MAX_INTEGRAL_TORQUE = 6.0  # N m: the integral's bound per joint, as servo torque (kp x offset)


def _observation_without_images(self, physics) -> collections.OrderedDict:
    """gym-aloha's task observation minus its three 640x480 renders (the images are empty)."""
    obs = collections.OrderedDict()
    obs["qpos"] = self.get_qpos(physics)
    obs["qvel"] = self.get_qvel(physics)
    obs["env_state"] = self.get_env_state(physics)
    obs["images"] = {"top": np.zeros((0, 0, 3), dtype=np.uint8)}
    return obs


class GymAlohaEnv(KeyframeEnv):
    """A gym-aloha task with keyframe actions (module docstring).

    Args take `BimanualEnv`'s meaning: ``task`` a gym-aloha task name (``aloha_transfer_cube``,
    ``aloha_insertion``); ``cameras`` names (or a `CameraConfig`) among the library's six
    roles; ``max_episode_steps`` a keyframe limit on top of gym-aloha's 300 control steps;
    ``controller`` keyframe timing (default `GYM_ALOHA_CONTROLLER`).
    """

    info_entries: ClassVar[dict[str, torch.dtype]] = {TASK_STAGE: torch.int64}
    model_cameras: ClassVar[dict[str, str]] = GYM_ALOHA_CAMERAS

    def __init__(
        self,
        task: str,
        cameras: Sequence[str] | CameraConfig = (),
        image_size: int = 128,
        depth: bool = False,
        points: bool = False,
        max_episode_steps: int | None = None,
        controller: ControllerConfig | None = None,
        render_mode: str | None = None,
        record: bool = False,
        task_options: Mapping[str, Any] | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = make_task(task, **(task_options or {}))
        if self.task.arm_variation.active:
            raise ValueError(
                f"{task!r} runs on gym-aloha's own reset: start_posture and ik_posture apply to "
                "the library's own tasks only"
            )
        if not isinstance(self.task, GymAlohaTask):
            raise ValueError(f"{task!r} is not a gym-aloha task; use BimanualEnv for it")
        self.robot = make_robot(self.task.robot)
        self.render_mode, self.record = render_mode, record
        self.camera_config = (
            cameras
            if isinstance(cameras, CameraConfig)
            else CameraConfig(tuple(cameras), image_size, image_size, True, depth, points)
        )
        import gym_aloha  # noqa: F401  (registers gym-aloha's ids; the ``aloha`` extra)

        self._aloha = gym.make(
            self.task.gym_id, obs_type="pixels_agent_pos", disable_env_checker=True
        )
        inner = self._aloha.unwrapped._env  # gym-aloha's dm_control environment
        inner.task.get_observation = types.MethodType(_observation_without_images, inner.task)
        self.control_limit = int(self._aloha.spec.max_episode_steps)
        self.model, self.data = inner.physics.model.ptr, inner.physics.data.ptr
        self.task.bind(self.model)
        self.controller = KeyframeController(
            self.robot, self.model, self.data, controller or GYM_ALOHA_CONTROLLER
        )
        # the library's rendering defaults (no multisampling, no shadows: 7x faster here);
        # visual settings only, read by this env's own renderers
        self.model.vis.quality.offsamples = 0
        self.model.light_castshadow[:] = 0
        self.cameras = CameraRig(self.model, self.camera_config, self.model_cameras)
        # a bounded integral: pressing on an object or the table never winds up a large force
        gains = self.model.actuator_gainprm[self.controller.arm_actuators, 0]
        self._max_offset = MAX_INTEGRAL_TORQUE / gains
        self._render_rig = None
        self.max_episode_steps = int(max_episode_steps or self.task.max_keyframe_steps)
        self._grippers = [self.model.body(f"{ARM_ROOTS[a]}/gripper_link").id for a in ARM_ROOTS]
        self._tcp_offsets = np.array([tcp_offsets()[a] for a in self.robot.arm_names])
        self._tcp_reference = self._home_tcp_quaternions()
        low, high = keyframe_action_bounds(self.robot)
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
        self.observation_space = observation_space(
            self.robot, len(self.task.object_bodies), self.camera_config
        )
        self.ik_posture: np.ndarray | None = None
        self._steps = self._control_steps = self._stage = 0
        self._done = False
        self._offset = np.zeros(self.robot.n_joints)
        self._gripper_command = np.ones(len(self.robot.arm_names))
        self.trajectory: list[dict[str, np.ndarray]] = []
        self.keyframe_ends: list[int] = []

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._aloha.reset(seed=seed)  # gym-aloha places the objects from the seed
        self._steps = self._control_steps = self._stage = 0
        self._done = False
        self._offset = np.zeros(self.robot.n_joints)
        self._gripper_command = self.controller.gripper_openings()
        return self._start_episode()

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode has ended (success or gym-aloha's limit): reset")
        targets, openings, clipped = self.parse_keyframe(action)
        c = self.controller
        start = c.joint_positions()
        result = c.ik.solve(targets, start, seed=self.ik_posture)

        goal = result.joints  # failed arms keep their current joints
        report = ExecutionReport(ik_failure=~result.success, joint_goal=goal.copy())
        dt = c.config.control_dt
        reached = [targets[arm][0] for arm in self.robot.arm_names]
        distance = float(np.max(np.linalg.norm(self.tcp_poses()[:, :3] - reached, axis=1)))
        motion = max(1, round(c.motion_time(start, goal, distance) / dt))
        references = start + minimum_jerk(np.arange(1, motion + 1) / motion)[:, None] * (
            goal - start
        )
        hold = [c.config.settle_time]
        if not np.array_equal(openings, self._gripper_command):  # no wait for a still gripper
            hold.insert(0, c.config.gripper_time)
        phases = [(references, self._gripper_command)]
        phases += [(np.repeat(goal[None], max(1, round(t / dt)), 0), openings) for t in hold]
        success = truncated = False
        for joints, grippers in phases:
            self._gripper_command = grippers
            for reference in joints:
                success, truncated = self._control_step(reference, grippers, report)
                if success or truncated:
                    break
            if success or truncated:
                break
        self._record_step(report)
        self._steps += 1
        truncated = (truncated or self._steps >= self.max_episode_steps) and not success
        self._done = success or truncated
        return (
            self._observation(),
            float(success),
            success,
            truncated,
            self._info(report, success, clipped),
        )

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._render_rig is None:
            config = CameraConfig(("overhead",), 256, 256)
            self._render_rig = CameraRig(self.model, config, self.model_cameras)
        return self._render_rig.render(self.data)[RGB]["overhead"]

    def close(self):
        self.cameras.close()
        if self._render_rig is not None:
            self._render_rig.close()
        self._aloha.close()

    # -- execution -------------------------------------------------------------------------
    def _control_step(self, joints: np.ndarray, grippers: np.ndarray, report: ExecutionReport):
        """One of gym-aloha's control steps toward arm ``joints`` [12] and gripper openings
        [2] -> (success, gym-aloha's time limit reached)."""
        # integral action on top of gym-aloha's proportional servos: their wrist gains (10-50
        # N m/rad) against joint friction (30-60 N m) and gravity leave centimetres of TCP error
        self._offset += INTEGRAL_GAIN * (joints - self.controller.joint_positions())
        np.clip(self._offset, -self._max_offset, self._max_offset, out=self._offset)
        command = joints + self._offset
        action = np.empty(14, dtype=np.float32)
        for k, arm in enumerate(self.robot.arm_names):
            fingers = self.robot.gripper_positions(arm, float(grippers[k]))
            action[7 * k : 7 * k + 6] = command[self.robot.arm_slice(arm)]
            action[7 * k + 6] = _normalised_gripper(fingers[0])
        _, reward, _, truncated, info = self._aloha.step(action)
        self._stage = max(self._stage, int(reward))
        self._control_steps += 1
        report.control_steps += 1
        report.physics_steps += self.controller.substeps
        self.controller.check_contacts(report)
        self._after_control_step()
        return bool(info["is_success"]), bool(truncated)

    # -- observations ----------------------------------------------------------------------
    def tcp_poses(self) -> np.ndarray:
        """[2, 7] TCP position and (w, x, y, z) quaternion per arm, signed as `BimanualEnv`'s:
        the library's TCP (between the finger pads) on gym-aloha's gripper links."""
        return self._tcp_poses(self.data)

    def _tcp_poses(self, data: mujoco.MjData, reference: np.ndarray | None = None) -> np.ndarray:
        out = np.empty((len(self._grippers), 7))
        for k, body in enumerate(self._grippers):
            rotation = data.xmat[body].reshape(3, 3)
            out[k, :3] = data.xpos[body] + rotation @ self._tcp_offsets[k]
            mujoco.mju_mat2Quat(out[k, 3:], data.xmat[body])
        reference = self._tcp_reference if reference is None else reference
        out[:, 3:] = sign_toward(out[:, 3:], reference)
        return out

    def _home_tcp_quaternions(self) -> np.ndarray:
        data = mujoco.MjData(self.model)
        data.qpos[:] = self.robot.home_qpos(self.model)
        mujoco.mj_kinematics(self.model, data)
        identity = np.tile([1.0, 0.0, 0.0, 0.0], (len(self._grippers), 1))
        return self._tcp_poses(data, identity)[:, 3:]

    def _info(self, report: ExecutionReport, success: bool, clipped: bool) -> dict:
        return {**super()._info(report, success, clipped), TASK_STAGE: np.int64(self._stage)}


def _normalised_gripper(finger_position: float) -> float:
    """gym-aloha's gripper action (0 closed, 1 open) for a finger joint position (m), by
    gym-aloha's own normalisation."""
    from gym_aloha.constants import normalize_puppet_gripper_position

    return float(normalize_puppet_gripper_position(finger_position))
