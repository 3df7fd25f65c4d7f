"""`BimanualIK`: TCP-pose inverse kinematics for both arms with PlaCo.

Each arm is solved as its own problem (the arms share no joint), by iterating PlaCo's QP
(a soft frame task on the TCP, a small regulariser, hard joint limits) from the seed until the
residuals fall under tolerance, progress stalls, or the iteration budget runs out. If the seeded
solve fails, a bounded number of restarts from random in-limit configurations follows. A seeded
solution that ends pressed on a joint limit the seed was not at is kept only if no restart finds
one off the limits and nearer the seed: the local QP can slide the long way into a limit (the
ViperX's forearm roll from home to a hand pointing down lands on its +pi stop, where a 2 degree
change of the target flips the wrist), while a solution nearer the seed lies mid-range.
A failed arm is a result, not an exception: it reports ``success=False`` and keeps its current
joints. Malformed input (NaN, wrong shape, zero quaternion, unknown arm) raises ``ValueError``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import placo

from kstar_rl.geometry import as_finite_vector, as_position, as_unit_quaternion, pose_matrix
from kstar_rl.robots.description import BimanualRobot


@dataclass(frozen=True)
class IKConfig:
    """Settings of `BimanualIK`.

    Attributes:
        position_tolerance: success threshold on the TCP position residual (m).
        orientation_tolerance: success threshold on the TCP orientation residual (rad).
        max_iterations: QP iterations per attempt.
        restarts: attempts from random in-limit configurations after the seeded one fails
            (0: only the seed; restart solutions may lie far from the current joints).
        regularization: weight of PlaCo's joint-velocity regulariser (damps large steps).
        orientation_weight: weight of the orientation part of the frame task (position: 1).
        posture_weight: weight of the soft pull toward ``posture`` when one is given.
        stall_iterations: stop an attempt when the residual has not shrunk by ``stall_ratio``
            over this many iterations.
        stall_ratio: see ``stall_iterations``.
        polish_factor: within this multiple of both tolerances an attempt is never stopped for
            stalling (final convergence near singular or limit configurations is slow), only
            by ``max_iterations``.
        limit_margin: a joint closer than this to a limit (rad or m) is on the limit.
        limit_restarts: restarts tried when the seeded solution ends on a limit the seed was
            not on (0: keep it); the successful one nearest the seed, off the limits and nearer
            than the solution on the limit, wins.
        seed: seed of the restart generator, fresh for every solve (equal inputs, equal result).
    """

    position_tolerance: float = 1e-3
    orientation_tolerance: float = 1e-2
    max_iterations: int = 60
    restarts: int = 60
    regularization: float = 1e-3
    orientation_weight: float = 1.0
    posture_weight: float = 1e-4
    stall_iterations: int = 5
    stall_ratio: float = 0.9
    polish_factor: float = 10.0
    limit_margin: float = 0.02
    limit_restarts: int = 16
    seed: int = 0

    def __post_init__(self):
        for name in ("position_tolerance", "orientation_tolerance", "regularization"):
            if not getattr(self, name) > 0:
                raise ValueError(f"IKConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.max_iterations < 1 or self.restarts < 0 or self.stall_iterations < 1:
            raise ValueError(
                "IKConfig needs max_iterations >= 1, restarts >= 0 and stall_iterations >= 1, "
                f"got {self.max_iterations}, {self.restarts}, {self.stall_iterations}"
            )
        if self.limit_margin < 0 or self.limit_restarts < 0:
            raise ValueError(
                "IKConfig needs limit_margin >= 0 and limit_restarts >= 0, "
                f"got {self.limit_margin}, {self.limit_restarts}"
            )


@dataclass(frozen=True)
class IKResult:
    """Per-arm outcome of a bimanual solve; arrays are ordered as ``robot.arm_names``.

    An arm without a target keeps its joints, counts as a success, and has NaN residuals.
    """

    joints: np.ndarray  # [n_joints] solution (failed or idle arms: their current joints)
    success: np.ndarray  # [2] bool
    position_error: np.ndarray  # [2] m
    orientation_error: np.ndarray  # [2] rad
    iterations: np.ndarray  # [2] QP iterations spent, all attempts together
    attempts: np.ndarray  # [2] attempts made (1 = the seed alone)

    @property
    def all_success(self) -> bool:
        return bool(self.success.all())


class BimanualIK:
    """Inverse kinematics of both arms' TCPs on the robot's kinematic description.

    Args:
        robot: the bimanual robot.
        config: solver settings.

    Example:
        >>> import numpy as np
        >>> from kstar_rl.robots import BimanualIK, Kinematics, make_robot
        >>> robot = make_robot("panda")
        >>> ik = BimanualIK(robot)
        >>> target = {"left": ([0.2, 0.3, 1.0], [0, 1, 0, 0]), "right": None}
        >>> result = ik.solve(target, robot.home)
        >>> bool(result.success[0]), bool(result.success[1])
        (True, True)
    """

    def __init__(self, robot: BimanualRobot, config: IKConfig | None = None):
        self.robot = robot
        self.config = config or IKConfig()
        flags = placo.Flags.ignore_collisions
        if robot.description_format == "mjcf":
            flags |= placo.Flags.mjcf
        self._wrapper = placo.RobotWrapper(str(robot.description_path), flags)
        missing = [j for j in robot.joint_names if j not in set(self._wrapper.joint_names())]
        if missing:
            raise ValueError(f"{robot.description_path.name} lacks joints {missing}")
        # Every joint starts inside its limits (fingers mid-range, arms at home): PlaCo keeps
        # hard limits on masked joints too, and one joint outside makes the QP infeasible.
        for name, value in zip(robot.joint_names, robot.home, strict=True):
            self._wrapper.set_joint(name, float(value))
        for arm in robot.arm_names:
            for name, value in zip(
                robot.arms[arm].gripper_joint_names, robot.gripper_positions(arm, 0.5), strict=True
            ):
                self._wrapper.set_joint(name, float(value))
        self._lower, self._upper = robot.joint_limits.T.copy()
        self._solvers, self._frame_tasks, self._posture_tasks = {}, {}, {}
        for arm in robot.arm_names:
            self._build_arm_solver(arm)

    def _build_arm_solver(self, arm: str) -> None:
        cfg, robot = self.config, self.robot
        solver = placo.KinematicsSolver(self._wrapper)
        solver.mask_fbase(True)
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(False)
        own = set(robot.arms[arm].joint_names)
        for name in self._wrapper.joint_names():
            if name not in own:
                solver.mask_dof(name)
        frame = solver.add_frame_task(robot.arms[arm].tcp_frame, np.eye(4))
        frame.configure(f"{arm}_tcp", "soft", 1.0, cfg.orientation_weight)
        posture = solver.add_joints_task()
        posture.configure(f"{arm}_posture", "soft", 0.0)
        solver.add_regularization_task(cfg.regularization)
        self._solvers[arm] = solver
        self._frame_tasks[arm] = frame
        self._posture_tasks[arm] = posture

    # -- public ----------------------------------------------------------------------------
    def solve(
        self,
        targets: Mapping[str, tuple | None],
        current_joints,
        seed=None,
        posture=None,
    ) -> IKResult:
        """Joint angles that put each targeted TCP at its pose.

        Args:
            targets: arm name -> ``(position [3], quaternion (w, x, y, z) [4])`` or ``None``
                (that arm keeps its current joints). Quaternions are normalised; zero raises.
            current_joints: ``[n_joints]`` present arm joints (``robot.joint_names`` order).
            seed: optional ``[n_joints]`` start of the iteration (default: ``current_joints``).
            posture: optional ``[n_joints]`` configuration the solution is softly pulled toward.
        """
        robot = self.robot
        current = self._as_joints(current_joints, "current_joints")
        start = current if seed is None else self._as_joints(seed, "seed")
        preferred = None if posture is None else self._as_joints(posture, "posture")
        unknown = set(targets) - set(robot.arm_names)
        if unknown:
            raise ValueError(f"unknown arm(s) {sorted(unknown)}; expected {robot.arm_names}")
        parsed = {}
        for arm, target in targets.items():
            if target is None:
                continue
            if len(target) != 2:
                raise ValueError(
                    f"target for {arm!r} must be (position, quaternion), got {target!r}"
                )
            parsed[arm] = pose_matrix(
                as_position(target[0], f"{arm} target position"),
                as_unit_quaternion(target[1], f"{arm} target quaternion"),
            )
        joints = current.copy()
        n_arms = len(robot.arm_names)
        success = np.ones(n_arms, dtype=bool)
        pos_err = np.full(n_arms, np.nan)
        ori_err = np.full(n_arms, np.nan)
        iterations = np.zeros(n_arms, dtype=np.int64)
        attempts = np.zeros(n_arms, dtype=np.int64)
        for k, arm in enumerate(robot.arm_names):
            if arm not in parsed:
                continue
            sl = robot.arm_slice(arm)
            outcome = self._solve_arm(arm, parsed[arm], start[sl], preferred)
            q, ok, pos_err[k], ori_err[k], iterations[k], attempts[k] = outcome
            success[k] = ok
            if ok:
                joints[sl] = q
        return IKResult(joints, success, pos_err, ori_err, iterations, attempts)

    # -- internals -------------------------------------------------------------------------
    def _as_joints(self, value, name: str) -> np.ndarray:
        return as_finite_vector(value, self.robot.n_joints, name, f" for {self.robot.name!r}")

    def _solve_arm(self, arm: str, target: np.ndarray, start: np.ndarray, posture):
        cfg = self.config
        sl = self.robot.arm_slice(arm)
        names = self.robot.arms[arm].joint_names
        lo, hi = self._lower[sl], self._upper[sl]
        self._frame_tasks[arm].T_world_frame = target
        posture_task = self._posture_tasks[arm]

        def pull(weight: float) -> None:
            posture_task.configure(f"{arm}_posture", "soft", weight)

        if posture is not None:
            posture_task.set_joints(dict(zip(names, map(float, posture[sl]), strict=True)))
        pull(cfg.posture_weight if posture is not None else 0.0)
        best = None
        total = 0
        # A fresh generator per solve: the result depends on the inputs only, not on history.
        rng = np.random.default_rng(cfg.seed)
        for attempt in range(cfg.restarts + 1):
            q0 = np.clip(start, lo, hi) if attempt == 0 else rng.uniform(lo, hi)
            q, ok, pe, oe, its = self._iterate(arm, names, q0, target)
            total += its
            if not ok and posture is not None:
                # the pull trades a little TCP error for posture, which can leave a reachable
                # target just outside the tolerance: finish from there without it
                pull(0.0)
                q, ok, pe, oe, its = self._iterate(arm, names, q, target)
                total += its
                pull(cfg.posture_weight)
            if best is None or pe + oe < best[2] + best[3]:
                best = (q, ok, pe, oe)
            if ok:
                break
        attempts = attempt + 1
        if attempts == 1 and best[1] and self._slid_onto_limit(best[0], start, lo, hi):
            off_limits, extra = self._off_limit_restarts(
                arm, names, target, start, lo, hi, rng, float(np.linalg.norm(best[0] - start))
            )
            total, attempts = total + extra, attempts + cfg.limit_restarts
            if off_limits is not None:
                best = off_limits
        return (*best, total, attempts)

    def _on_limit(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        margin = self.config.limit_margin
        return (q - lo < margin) | (hi - q < margin)

    def _slid_onto_limit(self, q, start, lo, hi) -> bool:
        if self.config.limit_restarts == 0:
            return False
        return bool(np.any(self._on_limit(q, lo, hi) & ~self._on_limit(start, lo, hi)))

    def _off_limit_restarts(self, arm, names, target, start, lo, hi, rng, within):
        """The successful restart nearest ``start`` with no joint on a limit, if it is nearer
        than ``within`` (the solution on the limit), or None."""
        best, distance, total = None, within, 0
        for _ in range(self.config.limit_restarts):
            q, ok, pe, oe, its = self._iterate(arm, names, rng.uniform(lo, hi), target)
            total += its
            d = float(np.linalg.norm(q - start))
            if ok and not self._on_limit(q, lo, hi).any() and d < distance:
                best, distance = (q, ok, pe, oe), d
        return best, total

    def _iterate(self, arm, names, q0, target):
        cfg, wrapper, solver = self.config, self._wrapper, self._solvers[arm]
        tcp = self.robot.arms[arm].tcp_frame
        for name, value in zip(names, q0, strict=True):
            wrapper.set_joint(name, float(value))
        wrapper.update_kinematics()
        history = []
        pe = oe = np.inf
        iterations = 0
        while iterations < cfg.max_iterations:
            iterations += 1
            solver.solve(True)
            wrapper.update_kinematics()
            pe, oe = _pose_error(wrapper.get_T_world_frame(tcp), target)
            if pe <= cfg.position_tolerance and oe <= cfg.orientation_tolerance:
                break
            history.append(pe + oe)
            close = pe <= cfg.polish_factor * cfg.position_tolerance and (
                oe <= cfg.polish_factor * cfg.orientation_tolerance
            )
            if (
                not close
                and len(history) > cfg.stall_iterations
                and history[-1] > cfg.stall_ratio * history[-1 - cfg.stall_iterations]
            ):
                break
        q = np.array([wrapper.get_joint(name) for name in names])
        ok = pe <= cfg.position_tolerance and oe <= cfg.orientation_tolerance
        return q, ok, pe, oe, iterations


def _pose_error(current: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation-angle (rad) residuals of two 4x4 poses.

    Scalar arithmetic: this runs once per QP iteration, where numpy's per-call overhead on 3x3
    arrays costs more than PlaCo's solve.
    """
    (a00, a01, a02, ax), (a10, a11, a12, ay), (a20, a21, a22, az), _ = current.tolist()
    (b00, b01, b02, bx), (b10, b11, b12, by), (b20, b21, b22, bz), _ = target.tolist()
    position = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)
    # r = a^T b; angle = atan2(|vee(r - r^T)| / 2, (trace(r) - 1) / 2)
    r00 = a00 * b00 + a10 * b10 + a20 * b20
    r11 = a01 * b01 + a11 * b11 + a21 * b21
    r22 = a02 * b02 + a12 * b12 + a22 * b22
    r21 = a01 * b02 + a11 * b12 + a21 * b22
    r12 = a02 * b01 + a12 * b11 + a22 * b21
    r02 = a00 * b02 + a10 * b12 + a20 * b22
    r20 = a02 * b00 + a12 * b10 + a22 * b20
    r10 = a01 * b00 + a11 * b10 + a21 * b20
    r01 = a00 * b01 + a10 * b11 + a20 * b21
    sin = math.sqrt((r21 - r12) ** 2 + (r02 - r20) ** 2 + (r10 - r01) ** 2) / 2
    cos = (r00 + r11 + r22 - 1) / 2
    return position, math.atan2(sin, cos)
