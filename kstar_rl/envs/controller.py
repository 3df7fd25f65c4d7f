"""`KeyframeController`: execute one keyframe (a TCP pose and gripper state per arm).

Sequence per keyframe: PlaCo IK from the current joints (optionally pulled toward a posture) ->
a minimum-jerk joint-space motion tracked by the MuJoCo position servos (reference updated every
physics step) -> gripper motion -> settle. An arm whose target has no IK solution holds still
and is reported. Every control step (``control_dt``) a callback may record the state or stop
the motion early (task success).

Joint space was chosen over Cartesian interpolation: one IK solve per keyframe instead of one
per control step, and the motion never passes through an unreachable intermediate pose.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import mujoco
import numpy as np

from kstar_rl.envs.scene import geom_groups
from kstar_rl.robots import BimanualIK, BimanualRobot, IKConfig


def contiguous(index: np.ndarray) -> np.ndarray | slice:
    """``index`` as a slice when it is a contiguous ascending run (a view, not a gather)."""
    index = np.asarray(index)
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


@dataclass(frozen=True)
class ControllerConfig:
    """Timing and limits of keyframe execution.

    Attributes:
        control_dt: control period (s): servo targets update and callbacks run at this rate.
        max_joint_speed: peak joint speed of a motion (rad/s); sets each motion's duration.
        max_tcp_speed: peak TCP speed of a motion (m/s), or None: no bound beside the joints'
            (a short, fast move jerks what a gripper holds).
        min_motion_time, max_motion_time: bounds on one arm motion (s).
        gripper_time: time given to an opening/closing gripper (s).
        settle_time: time after the motion before the step ends (s).
        ik: IK settings (few restarts: solutions far from the current joints make big swings).
    """

    control_dt: float = 0.02
    max_joint_speed: float = 1.2
    max_tcp_speed: float | None = None
    min_motion_time: float = 0.3
    max_motion_time: float = 4.0
    gripper_time: float = 0.5
    settle_time: float = 0.2
    ik: IKConfig = field(default_factory=lambda: IKConfig(restarts=20))


@dataclass
class ExecutionReport:
    """What happened during one keyframe (or dense) step."""

    ik_failure: np.ndarray  # [2] bool, per arm
    physics_steps: int = 0
    control_steps: int = 0
    stopped_early: bool = False
    self_collision: bool = False  # any contact between the two arms
    table_collision: bool = False  # any contact between an arm and the table
    # [n_joints] the joints this step drives toward: the IK solution of the keyframe (an arm
    # whose IK failed keeps its starting joints), or a dense step's joint targets
    joint_goal: np.ndarray | None = None


def minimum_jerk(t: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk phase s(t) for t in [0, 1]: zero velocity and acceleration at both ends."""
    t = np.clip(t, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t**2)


class KeyframeController:
    """Drives the robots of a compiled scene through keyframes or dense joint targets."""

    def __init__(
        self,
        robot: BimanualRobot,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        config: ControllerConfig | None = None,
    ):
        self.robot, self.model, self.data = robot, model, data
        self.config = config or ControllerConfig()
        self.ik = BimanualIK(robot, self.config.ik)
        self.substeps = max(1, round(self.config.control_dt / model.opt.timestep))
        actuator_of_joint = {int(model.actuator_trnid[i, 0]): i for i in range(model.nu)}
        joint_ids = [model.joint(j).id for j in robot.joint_names]
        self.qpos_index = model.jnt_qposadr[joint_ids]
        self.qvel_index = model.jnt_dofadr[joint_ids]
        self.arm_actuators = np.array([actuator_of_joint[j] for j in joint_ids])
        self.finger_actuators, self.finger_qpos = {}, {}
        closed, opened = [], []
        for arm in robot.arm_names:
            ids = [model.joint(j).id for j in robot.arms[arm].gripper_joint_names]
            self.finger_actuators[arm] = np.array([actuator_of_joint[j] for j in ids])
            self.finger_qpos[arm] = model.jnt_qposadr[ids]
            c, o = robot.gripper_range(arm)
            closed.append(c)
            opened.append(o)
        # [n_arms, n_fingers] tables for the per-step gripper reading
        self._finger_index = np.array([self.finger_qpos[a] for a in robot.arm_names])
        self._finger_closed, self._finger_span = np.array(closed), np.array(opened) - closed
        self._finger_count = self._finger_index.shape[1]
        self._finger_ctrl = [(self.finger_actuators[a], a) for a in robot.arm_names]
        # slices where the indices are contiguous: the per-step reads and writes are views
        self.qpos_rows = contiguous(self.qpos_index)
        self.qvel_rows = contiguous(self.qvel_index)
        self.arm_ctrl = contiguous(self.arm_actuators)
        self.groups = geom_groups(model, robot)
        self.redundant = min(len(a.joint_names) for a in robot.arms.values()) > 6

    # -- state -----------------------------------------------------------------------------
    def joint_positions(self) -> np.ndarray:
        return self.data.qpos[self.qpos_rows].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self.qvel_rows].copy()

    def gripper_openings(self) -> np.ndarray:
        """[2] measured opening fraction (0 closed, 1 open), mean over the fingers."""
        q = self.data.qpos[self._finger_index]
        mean = ((q - self._finger_closed) / self._finger_span).sum(axis=1) / self._finger_count
        return np.minimum(np.maximum(mean, 0.0), 1.0)  # np.clip's dispatch costs 5 us here

    def hold(self, joints: np.ndarray | None = None, openings=None) -> None:
        """Set servo targets to ``joints`` (default: current) and gripper ``openings``."""
        self.data.ctrl[self.arm_ctrl] = self.joint_positions() if joints is None else joints
        if openings is not None:
            self.set_grippers(openings)

    def set_grippers(self, openings) -> None:
        ctrl = self.data.ctrl
        for (actuators, arm), opening in zip(self._finger_ctrl, openings, strict=True):
            ctrl[actuators] = self.robot.gripper_positions(arm, float(opening))

    # -- execution -------------------------------------------------------------------------
    def execute_keyframe(
        self,
        targets: Mapping[str, tuple[np.ndarray, np.ndarray]],
        openings: np.ndarray,
        posture: np.ndarray | None = None,
        on_control_step: Callable[[], bool] | None = None,
    ) -> ExecutionReport:
        """Move to the TCP ``targets`` (arm -> (position, unit quaternion)), then set the
        grippers to ``openings`` [2] and settle. ``on_control_step`` returning True stops.

        IK starts from the current joints, or from ``posture`` when one is given; on arms with
        more than 6 joints the posture also pulls softly (it picks among redundant solutions)."""
        cfg = self.config
        start = self.joint_positions()
        # a soft pull only helps a redundant arm choose; on a 6-joint arm it fights the pose
        pull = posture if self.redundant else None
        result = self.ik.solve(targets, start, seed=posture, posture=pull)
        goal = result.joints  # failed arms keep their current joints
        report = ExecutionReport(ik_failure=~result.success, joint_goal=goal.copy())
        duration = self.motion_time(start, goal)
        phases = [
            ("arm", duration),
            ("fingers", cfg.gripper_time),
            ("settle", cfg.settle_time),
        ]
        dt = self.model.opt.timestep
        for phase, length in phases:
            if phase == "fingers":
                self.set_grippers(openings)
            control_steps = max(1, round(length / (dt * self.substeps)))
            if phase == "arm":
                # the servo reference follows the profile at every physics step (a 20 ms
                # staircase shakes grasped objects loose), precomputed for the whole motion
                n = control_steps * self.substeps
                profile = minimum_jerk(np.arange(1, n + 1) / n)[:, None]
                references = (start + profile * (goal - start)).reshape(
                    control_steps, self.substeps, -1
                )
            for k in range(control_steps):
                if phase == "arm":
                    stop = self._control_step(report, on_control_step, references[k])
                else:
                    stop = self._control_step(report, on_control_step)
                if stop:
                    report.stopped_early = True
                    return report
        return report

    def motion_time(self, start: np.ndarray, goal: np.ndarray, tcp_distance: float = 0.0) -> float:
        """Duration (s) of the minimum-jerk motion from ``start`` to ``goal`` joints: the
        largest joint change at ``max_joint_speed`` peak speed (and the longest TCP path,
        ``tcp_distance`` in m, at ``max_tcp_speed``), within the configured bounds (a
        minimum-jerk profile peaks at 1.875 times its mean speed)."""
        cfg = self.config
        duration = 1.875 * float(np.max(np.abs(goal - start))) / cfg.max_joint_speed
        if cfg.max_tcp_speed is not None:
            duration = max(duration, 1.875 * tcp_distance / cfg.max_tcp_speed)
        return float(np.clip(duration, cfg.min_motion_time, cfg.max_motion_time))

    def execute_joints(
        self,
        joints: np.ndarray,
        openings: np.ndarray,
        on_control_step: Callable[[], bool] | None = None,
    ) -> ExecutionReport:
        """One control step toward dense joint targets [n_joints] and gripper openings [2]."""
        report = ExecutionReport(
            ik_failure=np.zeros(len(self.robot.arm_names), dtype=bool),
            joint_goal=np.array(joints, dtype=np.float64),
        )
        self.hold(joints, openings)
        report.stopped_early = self._control_step(report, on_control_step)
        return report

    def _control_step(self, report: ExecutionReport, on_control_step, references=None) -> bool:
        """Advance one control period; ``references`` [substeps, n_joints] are arm servo
        targets per physics step (default: hold the current targets). True: the callback
        says stop."""
        if references is None:
            mujoco.mj_step(self.model, self.data, self.substeps)
        else:
            ctrl, arm = self.data.ctrl, self.arm_ctrl
            for reference in references:
                ctrl[arm] = reference
                mujoco.mj_step(self.model, self.data)
        report.physics_steps += self.substeps
        report.control_steps += 1
        self.check_contacts(report)
        return bool(on_control_step and on_control_step())

    def check_contacts(self, report: ExecutionReport) -> None:
        """Flag arm-arm and arm-table contacts of the current state in ``report``."""
        n = self.data.ncon
        if n == 0:
            return
        # group codes 1 (left arm), 2 (right arm), 3 (table): products 2 = arm-arm, 3 or 6 =
        # arm-table; one multiply covers both contact orders
        codes = self.groups[self.data.contact.geom[:n]]
        product = (codes[:, 0] * codes[:, 1]).tolist()  # a few contacts: Python beats numpy
        report.self_collision |= 2 in product
        report.table_collision |= 3 in product or 6 in product
