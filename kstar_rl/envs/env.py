"""`BimanualEnv`: the gymnasium environment shared by every task.

Action (``action_mode="keyframe"``, the policy's unit): one keyframe, 8 numbers per arm
(left then right): TCP position (world, m), TCP orientation as a (w, x, y, z) quaternion, and
gripper opening (>= 0.5 open, < 0.5 closed). Positions outside the robot's workspace are clipped
to it and ``info["action_clipped"]`` says so; quaternions are normalised (zero raises); NaN or
a wrong shape raises ``ValueError``. ``action_mode="joint"``: dense control, one control step
per action: arm joint targets (clipped to the limits) then two gripper openings in [0, 1].

Observation (numpy): ``joint_pos``, ``joint_vel`` [n_joints], ``gripper`` [2] (measured opening),
``tcp_pose`` [2, 7] (position + quaternion), ``object_state`` [n_objects, 7], and for requested
cameras ``rgb``/``depth``/``points`` dictionaries keyed by camera name.

``info``: ``success``, ``ik_failure`` [2], ``self_collision`` (arm-arm contact during the step),
``table_collision`` (arm-table contact), ``physics_steps``, ``action_clipped``. Contacts are
sampled every control step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from kstar_rl.envs.cameras import CameraConfig, CameraRig
from kstar_rl.envs.controller import ControllerConfig, KeyframeController
from kstar_rl.envs.keyframe_env import (
    KeyframeEnv,
    keyframe_action_bounds,
    observation_space,
)
from kstar_rl.envs.scene import SCENES, build_scene
from kstar_rl.envs.task import Task
from kstar_rl.envs.tasks import make_task
from kstar_rl.geometry import as_finite_vector
from kstar_rl.keys import (
    ACTION,
    RGB,
)
from kstar_rl.robots import make_robot

ACTION_MODES = ("keyframe", "joint")
SETTLE_ON_RESET = 0.2  # s of physics after placing objects, so they rest on the table
JOINT_STEPS_PER_KEYFRAME = 50  # joint mode's default limit: 1 s of control per keyframe step


class BimanualEnv(KeyframeEnv):
    """A bimanual MuJoCo manipulation task.

    Args:
        task: a task name (``"lift_ball"``) or a `Task` instance.
        action_mode: ``"keyframe"`` (default) or ``"joint"``.
        cameras: camera names to render each step (default none: nothing is rendered), or a
            `CameraConfig` for size and modalities.
        image_size: square image size when ``cameras`` is a list of names.
        depth, points: also return depth maps / world-frame point clouds for those cameras.
        max_episode_steps: episode limit in actions (default: the task's keyframe limit, 25;
            in joint mode 50 x that, i.e. control steps).
        controller: keyframe execution settings.
        shadows, multisampling: rendering quality (off by default, for speed).
        render_mode: ``"rgb_array"`` renders the front camera in ``render()``.
        record: keep the dense trajectory (every control step) for demonstrations.
        task_options: constructor arguments of the named task (e.g. ``{"grasp_assist": True}``
            for sweep_dustpan).
    """

    def __init__(
        self,
        task: str | Task,
        action_mode: str = "keyframe",
        cameras: Sequence[str] | CameraConfig = (),
        image_size: int = 128,
        depth: bool = False,
        points: bool = False,
        max_episode_steps: int | None = None,
        controller: ControllerConfig | None = None,
        shadows: bool = False,
        multisampling: int = 0,
        render_mode: str | None = None,
        record: bool = False,
        task_options: Mapping[str, Any] | None = None,
    ):
        self._check_arguments(task, action_mode, render_mode, task_options)
        self.task = make_task(task, **(task_options or {})) if isinstance(task, str) else task
        self.robot = make_robot(self.task.robot)
        self.action_mode = action_mode
        self.render_mode = render_mode
        self.record = record
        if isinstance(cameras, CameraConfig):
            self.camera_config = cameras
        else:
            self.camera_config = CameraConfig(
                tuple(cameras), image_size, image_size, True, depth, points
            )
        self._build_simulation(shadows, multisampling, image_size, controller)
        self.max_episode_steps = self._episode_limit(max_episode_steps)
        self._tcp_sites = [self.model.site(f"{a}_tcp").id for a in self.robot.arm_names]
        self._tcp_reference = self._home_tcp_quaternions()
        self._action_low, self._action_high = self._action_bounds()
        self.action_space = spaces.Box(
            self._action_low.astype(np.float32), self._action_high.astype(np.float32)
        )
        self.observation_space = self._make_observation_space()
        self._steps = 0
        self._success = False
        self.trajectory: list[dict[str, np.ndarray]] = []
        self.keyframe_ends: list[int] = []
        self._gripper_command = np.ones(len(self.robot.arm_names))
        self.ik_posture: np.ndarray | None = None

    @staticmethod
    def _check_arguments(task, action_mode, render_mode, task_options) -> None:
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, got {action_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if task_options and not isinstance(task, str):
            raise ValueError("task_options apply to a task given by name, not to a Task instance")

    def _build_simulation(
        self,
        shadows: bool,
        multisampling: int,
        image_size: int,
        controller: ControllerConfig | None,
    ) -> None:
        """Scene + task objects compiled into one model, its data, the keyframe controller and
        the camera rig (the offscreen buffer sized for the largest image asked for)."""
        scene = dataclasses.replace(
            SCENES[self.task.robot], shadows=shadows, multisampling=multisampling
        )
        resolution = max(self.camera_config.height, self.camera_config.width, image_size)
        spec = build_scene(self.robot, scene, resolution)
        self.task.setup(spec, scene)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.task.bind(self.model)
        self.controller = KeyframeController(self.robot, self.model, self.data, controller)
        self.cameras = CameraRig(self.model, self.camera_config)
        self._render_rig = None

    def _episode_limit(self, max_episode_steps: int | None) -> int:
        """Actions per episode: the task's keyframe limit, in control steps in joint mode."""
        if max_episode_steps is None:
            max_episode_steps = self.task.max_keyframe_steps
            if self.action_mode == "joint":
                max_episode_steps *= JOINT_STEPS_PER_KEYFRAME
        return int(max_episode_steps)

    # -- spaces ----------------------------------------------------------------------------
    def _action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """float64 bounds of the action (the float32 space rounds them)."""
        n_arms = len(self.robot.arm_names)
        if self.action_mode == "joint":
            lo, hi = self.robot.joint_limits.T
            return np.concatenate([lo, np.zeros(n_arms)]), np.concatenate([hi, np.ones(n_arms)])
        return keyframe_action_bounds(self.robot)

    def _make_observation_space(self) -> spaces.Dict:
        return observation_space(self.robot, len(self.task.object_bodies), self.camera_config)

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:] = self.robot.home_qpos(model)
        self.task.reset(model, data, self.np_random)
        start, posture = self.task.arm_variation.draw(self.np_random, self.robot)
        if start is not None:
            data.qpos[self.controller.qpos_rows] = start
        self._gripper_command = np.ones(len(self.robot.arm_names))
        self.controller.hold(self.robot.home if start is None else start, self._gripper_command)
        mujoco.mj_forward(model, data)
        for _ in range(round(SETTLE_ON_RESET / model.opt.timestep)):
            mujoco.mj_step(model, data)
        self._steps = 0
        observation, info = self._start_episode()
        self.ik_posture = posture  # the episode's own IK posture (None: seeded from the joints)
        return observation, info

    def step(self, action):
        if self.action_mode == "keyframe":
            targets, openings, clipped = self.parse_keyframe(action)
            self._gripper_command = openings
            report = self.controller.execute_keyframe(
                targets, openings, posture=self.ik_posture, on_control_step=self._on_control_step
            )
        else:
            joints, openings, clipped = self.parse_joint_action(action)
            self._gripper_command = openings
            report = self.controller.execute_joints(
                joints, openings, on_control_step=self._on_control_step
            )
        self._record_step(report)
        self._steps += 1
        if report.physics_steps % self.controller.substeps or report.physics_steps == 0:
            success = self.task.success(self.model, self.data)
        else:  # the last physics step was a control step: its check is current
            success = self._success
        truncated = self._steps >= self.max_episode_steps and not success
        obs = self._observation()
        return obs, float(success), success, truncated, self._info(report, success, clipped)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._render_rig is None:
            self._render_rig = CameraRig(self.model, CameraConfig(("front",), 256, 256))
        return self._render_rig.render(self.data)[RGB]["front"]

    def close(self):
        self.cameras.close()
        if self._render_rig is not None:
            self._render_rig.close()

    # -- actions ---------------------------------------------------------------------------
    def parse_joint_action(self, action) -> tuple[np.ndarray, np.ndarray, bool]:
        a = as_finite_vector(action, self.action_space.shape[0], ACTION)
        clipped_action = np.minimum(np.maximum(a, self._action_low), self._action_high)
        clipped = bool((clipped_action != a).any())
        n = self.robot.n_joints
        return clipped_action[:n], clipped_action[n:], clipped

    # -- observations ----------------------------------------------------------------------
    def tcp_poses(self) -> np.ndarray:
        """[2, 7] TCP position and (w, x, y, z) quaternion per arm, from the scene.

        The quaternion's sign is the one nearer the arm's home orientation (q . q_home >= 0),
        not w >= 0: both robots' hands have w ~ 0 at home (Panda 0.0002, the ALOHA right arm
        0.0003), where w >= 0 flips x, y, z between +-1 at the slightest motion and the
        observation jumps while the hand stands still. Any sign is the same pose to the
        controller."""
        data, out = self.data, np.empty((len(self._tcp_sites), 7))
        for k, site in enumerate(self._tcp_sites):  # two arms: a loop beats fancy indexing
            out[k, :3] = data.site_xpos[site]
            quaternion = out[k, 3:]
            mujoco.mju_mat2Quat(quaternion, data.site_xmat[site])
            if quaternion @ self._tcp_reference[k] < 0:
                quaternion *= -1
        return out

    def _tcp_quaternions(self, data: mujoco.MjData) -> np.ndarray:
        """[2, 4] the TCP sites' (w, x, y, z) orientations in ``data``, as MuJoCo signs them."""
        out = np.empty((len(self._tcp_sites), 4))
        for k, site in enumerate(self._tcp_sites):
            mujoco.mju_mat2Quat(out[k], data.site_xmat[site])
        return out

    def _home_tcp_quaternions(self) -> np.ndarray:
        """[2, 4] the TCP orientations at the home pose: the sign reference of `tcp_poses`."""
        data = mujoco.MjData(self.model)
        data.qpos[:] = self.robot.home_qpos(self.model)
        mujoco.mj_kinematics(self.model, data)
        return self._tcp_quaternions(data)

    # -- dense recording -------------------------------------------------------------------
    def _on_control_step(self) -> bool:
        self.task.on_control_step(self.model, self.data, self._gripper_command)
        self._after_control_step()
        self._success = self.task.success(self.model, self.data)
        return self._success
