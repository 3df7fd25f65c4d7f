"""`Task`: what one manipulation task adds to the shared scene.

A task module defines its objects (built into the MjSpec), where they go at reset (a random task
frame: position on the table and yaw, then object poses in that frame), its success check and its
instruction. Everything else — robots, table, cameras, control, observations — is the base's.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import ClassVar

import mujoco
import numpy as np

from kstar_rl.envs.arm_variation import ArmVariation
from kstar_rl.envs.scene import SceneConfig, geom_groups
from kstar_rl.robots import BimanualRobot


@dataclass(frozen=True)
class TaskFrame:
    """The task's origin on the table surface: world position and yaw (rad)."""

    position: np.ndarray
    yaw: float

    @property
    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_world(self, local) -> np.ndarray:
        """A point given in the task frame, in world coordinates."""
        return self.position + self.rotation @ np.asarray(local, dtype=np.float64)

    def direction(self, local) -> np.ndarray:
        """A direction given in the task frame, in world coordinates."""
        return self.rotation @ np.asarray(local, dtype=np.float64)

    def quaternion(self, extra_yaw: float = 0.0) -> np.ndarray:
        """(w, x, y, z) of the frame's yaw plus ``extra_yaw``."""
        half = (self.yaw + extra_yaw) / 2
        return np.array([np.cos(half), 0.0, 0.0, np.sin(half)])


class Task(abc.ABC):
    """Base of every task. Subclasses set the class attributes and implement the hooks.

    Attributes:
        name: registry name (``lift_ball``); the gymnasium id is derived from it.
        instruction: the language instruction (the paper's Table A).
        robot: ``"panda"`` or ``"aloha"``.
        object_bodies: free bodies whose poses form the low-dimensional object state.
        origin_low, origin_high: box (x, y) from which the task origin is drawn (world, m).
        yaw_range: the task frame's yaw is drawn from [-yaw_range, yaw_range] (rad).
        max_keyframe_steps: episode limit in keyframes (RLBench2: 25).
        entry_point: the gymnasium env class that runs the task (``module:Class``): the
            library's `BimanualEnv`, or an adapter around another benchmark's env.
    """

    name: ClassVar[str]
    instruction: ClassVar[str]
    robot: ClassVar[str] = "panda"
    object_bodies: ClassVar[tuple[str, ...]]
    origin_low: ClassVar[tuple[float, float]]
    origin_high: ClassVar[tuple[float, float]]
    yaw_range: ClassVar[float] = 0.0
    max_keyframe_steps: ClassVar[int] = 25
    entry_point: ClassVar[str] = "kstar_rl.envs.env:BimanualEnv"
    # varied start postures and IK postures (off by default; set by `make_task`'s options)
    arm_variation: ArmVariation = ArmVariation()

    def __init__(self):
        self.frame: TaskFrame | None = None
        self.table_height = 0.0

    # -- hooks -----------------------------------------------------------------------------
    @abc.abstractmethod
    def build(self, spec: mujoco.MjSpec, scene: SceneConfig) -> None:
        """Add the task's bodies to ``spec`` (objects as free bodies, markers as mocap)."""

    @abc.abstractmethod
    def place(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator):
        """Put the objects in place for a new episode (``self.frame`` is already drawn)."""

    @abc.abstractmethod
    def success(self, model: mujoco.MjModel, data: mujoco.MjData) -> bool:
        """Whether the task is solved in the current state."""

    def on_control_step(self, model: mujoco.MjModel, data: mujoco.MjData, gripper_command):
        """Called every control step with the commanded openings [2] (a grasp assist's hook)."""
        return None

    # -- shared machinery ------------------------------------------------------------------
    def setup(self, spec: mujoco.MjSpec, scene: SceneConfig) -> None:
        self.table_height = scene.table_height
        self.build(spec, scene)

    def bind(self, model: mujoco.MjModel) -> None:
        """Resolve names to ids once the scene is compiled."""
        self._body_ids = np.array([model.body(b).id for b in self.object_bodies])

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator):
        xy = rng.uniform(self.origin_low, self.origin_high)
        yaw = rng.uniform(-self.yaw_range, self.yaw_range) if self.yaw_range else 0.0
        self.frame = TaskFrame(np.array([xy[0], xy[1], self.table_height]), float(yaw))
        self.place(model, data, rng)

    def object_state(self, data: mujoco.MjData) -> np.ndarray:
        """[n_objects, 7]: position and (w, x, y, z) quaternion of each object body."""
        return np.concatenate([data.xpos[self._body_ids], data.xquat[self._body_ids]], axis=1)


# -- helpers for task modules -------------------------------------------------------------------
def add_free_body(
    spec: mujoco.MjSpec,
    name: str,
    geom_type: mujoco.mjtGeom,
    size,
    mass: float,
    rgba,
    friction=(1.0, 0.005, 0.0001),
    condim: int = 4,
) -> mujoco.MjsBody:
    """A free-floating rigid object with one geom of uniform density."""
    body = spec.worldbody.add_body(name=name)
    body.add_freejoint(name=f"{name}_free")
    body.add_geom(
        name=name,
        type=geom_type,
        size=size,
        mass=mass,
        rgba=rgba,
        friction=friction,
        condim=condim,
    )
    return body


def add_marker(spec: mujoco.MjSpec, name: str, size, rgba, geom_type=mujoco.mjtGeom.mjGEOM_BOX):
    """A non-colliding visual marker on a mocap body (moved at reset without recompiling)."""
    body = spec.worldbody.add_body(name=name, mocap=True)
    body.add_geom(
        name=name, type=geom_type, size=size, rgba=rgba, contype=0, conaffinity=0, group=1
    )
    return body


def set_free_pose(model: mujoco.MjModel, data: mujoco.MjData, body: str, position, quaternion):
    """Place a free body and zero its velocity."""
    joint = model.body(body).jntadr[0]
    qpos, qvel = model.jnt_qposadr[joint], model.jnt_dofadr[joint]
    data.qpos[qpos : qpos + 3] = position
    data.qpos[qpos + 3 : qpos + 7] = quaternion
    data.qvel[qvel : qvel + 6] = 0.0


def set_mocap_pose(model: mujoco.MjModel, data: mujoco.MjData, body: str, position, quaternion):
    mocap = model.body(body).mocapid[0]
    data.mocap_pos[mocap] = position
    data.mocap_quat[mocap] = quaternion


def geom_mask(model: mujoco.MjModel, geom_ids) -> np.ndarray:
    """Boolean mask over the model's geoms, for fast contact queries with `touching`."""
    mask = np.zeros(model.ngeom, dtype=bool)
    mask[np.asarray(geom_ids, dtype=int)] = True
    return mask


def finger_masks(model: mujoco.MjModel, robot: BimanualRobot, arm: str) -> list[np.ndarray]:
    """One geom mask per finger of ``arm``: the geoms of each body that a gripper joint moves."""
    return [
        geom_mask(model, np.flatnonzero(model.geom_bodyid == model.joint(joint).bodyid[0]))
        for joint in robot.arms[arm].gripper_joint_names
    ]


def arm_mask(model: mujoco.MjModel, robot: BimanualRobot, arm: str) -> np.ndarray:
    """Mask of every geom of ``arm`` (links, hand and fingers)."""
    return geom_groups(model, robot) == robot.arm_names.index(arm) + 1


def touching(data: mujoco.MjData, mask_a: np.ndarray, mask_b: np.ndarray) -> bool:
    """Whether any geom of ``mask_a`` is in contact with any of ``mask_b`` (see `geom_mask`).

    Runs every control step: boolean indexing, not ``np.isin`` (10x slower here).
    """
    n = data.ncon
    if n == 0:
        return False
    g1, g2 = data.contact.geom1[:n], data.contact.geom2[:n]
    return bool(np.any((mask_a[g1] & mask_b[g2]) | (mask_a[g2] & mask_b[g1])))


def rectangles_overlap(centre_a, half_a, yaw_a, centre_b, half_b, yaw_b) -> bool:
    """Whether two oriented rectangles in the plane intersect (separating-axis test).

    Scalar arithmetic: a success check runs it every control step, and NumPy's per-call cost
    on 2-vectors made it most of push_box's env overhead (docs/performance.md)."""
    ca, sa, cb, sb = math.cos(yaw_a), math.sin(yaw_a), math.cos(yaw_b), math.sin(yaw_b)
    a_axes, b_axes = ((ca, sa), (-sa, ca)), ((cb, sb), (-sb, cb))
    half_a, half_b = (float(half_a[0]), float(half_a[1])), (float(half_b[0]), float(half_b[1]))
    dx, dy = float(centre_b[0]) - float(centre_a[0]), float(centre_b[1]) - float(centre_a[1])

    def radius(axes, half, ux, uy) -> float:
        return sum(abs(x * ux + y * uy) * h for (x, y), h in zip(axes, half, strict=True))

    for ux, uy in (*a_axes, *b_axes):
        if abs(dx * ux + dy * uy) > radius(a_axes, half_a, ux, uy) + radius(b_axes, half_b, ux, uy):
            return False
    return True


def yaw_of(quaternion) -> float:
    """Rotation about world z of a (w, x, y, z) quaternion."""
    w, x, y, z = quaternion
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
