"""sweep_dustpan — "Sweep the dust to the pan.": one arm sweeps five dirt cubes into a dustpan
that the other arm holds steady.

A push broom (handle 0.011 x 0.011 x 0.60, head 0.26 x 0.04 x 0.04, 0.445 kg) leans against a
0.1 x 0.1 x 0.5 holder post; its handle meets the head at `HANDLE_TILT` so that the head lies
flat when the handle leans back, as a push broom's does. The dustpan (a free body) lies with its
mouth towards the dirt, a ramp at the mouth and a grip post at its back. Five 1 cm dirt cubes
are scattered in a 0.19 x 0.27 region in front of it. The left arm pulls the broom off the
holder and sweeps; the right arm holds the pan by its grip, or the broom's head, riding up the
ramp, shoves the pan away. Success: all five cubes inside the 0.25 x 0.15 x 0.05 volume on the
pan (in the pan's frame, so a pan that moved is judged where it is).

Randomisation (tasks.md): the scene is static; only the dirt moves (position and yaw).

Contact physics throughout: the fingers' position servos squeeze the 11 mm handle with about
5 N each, which holds the broom only while the head slides easily; the head's friction on the
table sets whether the broom twists in the hand (expert success, physics only, by head friction:
0.3 -> 0/20, 0.15 -> 0/40, 0.1 -> 33/40, 0.05 -> 40/40), so the head is a low-friction pad of
0.05. ``SweepDustpan(grasp_assist=True)`` adds attach-on-close for policies whose grasps are
less exact: a left gripper commanded closed with both fingers on the handle welds the broom to
the hand where it is held, and opening releases it (dirt, ramp and pan stay contact physics).
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import Task, add_free_body, finger_masks, geom_mask, set_free_pose, touching
from kstar_rl.geometry import matrix_to_quaternion
from kstar_rl.robots import make_robot

HOLDER_HALF = np.array([0.05, 0.05, 0.25])
HOLDER_POS = np.array([-0.18, 0.38])  # task frame
HANDLE_HALF = np.array([0.0055, 0.0055, 0.30])
HANDLE_MASS = 0.145
HEAD_HALF = np.array([0.13, 0.02, 0.02])
HEAD_MASS = 0.30
HANDLE_TILT = np.deg2rad(20.0)  # the handle leans back (towards +y) by this from vertical
HEAD_FRICTION = 0.05  # the head slides on the table (a priority geom: its friction is used)
# the handle's axis from the head's top towards its end, in the broom's (head's) frame
HANDLE_AXIS = np.array([0.0, np.sin(HANDLE_TILT), np.cos(HANDLE_TILT)])

PAN_CENTRE = np.array([0.0, -0.30])  # task frame: centre of the success volume
PAN_FLOOR_HALF = np.array([0.15, 0.08, 0.0015])
PAN_WALL = 0.004  # wall half thickness
PAN_WALL_HEIGHT = 0.03
RAMP_LENGTH = 0.04
GRIP_HALF = np.array([0.012, 0.012, 0.06])
PAN_MASS = 0.35
SUCCESS_HALF = np.array([0.125, 0.075, 0.025])  # 0.25 x 0.15 x 0.05 above the pan's floor

DIRT_COUNT = 5
DIRT_HALF = 0.005
DIRT_MASS = 0.002
DIRT_CENTRE = np.array([0.0, -0.05])
DIRT_REGION_HALF = np.array([0.095, 0.135])
DIRT_MIN_SPACING = 0.02


def broom_rest_pose() -> tuple[np.ndarray, float]:
    """Where the broom's head rests (task frame) with its handle on the holder's top front edge."""
    face_y = HOLDER_POS[1] - HOLDER_HALF[1]
    rise = 2 * HOLDER_HALF[2] - 2 * HEAD_HALF[2]  # head top to the holder's top
    y = face_y - HANDLE_HALF[1] / np.cos(HANDLE_TILT) - rise * np.tan(HANDLE_TILT)
    return np.array([HOLDER_POS[0], y, HEAD_HALF[2]]), 0.0


def handle_end() -> np.ndarray:
    """The handle's free end in the broom's frame (origin at the head's centre)."""
    return np.array([0.0, 0.0, HEAD_HALF[2]]) + 2 * HANDLE_HALF[2] * HANDLE_AXIS


class SweepDustpan(Task):
    name = "sweep_dustpan"
    instruction = "Sweep the dust to the pan."
    object_bodies = ("broom", "dustpan", *(f"dirt_{i}" for i in range(DIRT_COUNT)))
    origin_low = (0.15, 0.0)
    origin_high = (0.15, 0.0)
    sweeping_arm = "left"

    def __init__(self, grasp_assist: bool = False, head_friction: float = HEAD_FRICTION):
        super().__init__()
        if not head_friction > 0:
            raise ValueError(f"head_friction must be > 0, got {head_friction!r}")
        self.grasp_assist = bool(grasp_assist)
        self.head_friction = float(head_friction)

    def build(self, spec, scene):
        # the scene is static: the holder is part of the world, placed at the fixed task origin
        origin = np.array([*self.origin_low, scene.table_height])
        holder = spec.worldbody.add_body(
            name="broom_holder", pos=origin + [*HOLDER_POS, HOLDER_HALF[2]]
        )
        holder.add_geom(
            name="broom_holder",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=HOLDER_HALF,
            rgba=[0.45, 0.3, 0.2, 1],
        )
        self._build_broom(spec, self.head_friction)
        if self.grasp_assist:
            robot = make_robot(self.robot)
            spec.add_equality(
                name="broom_grasp",
                type=mujoco.mjtEq.mjEQ_WELD,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=robot.arms[self.sweeping_arm].tcp_frame,
                name2="broom",
                active=False,
            )
        self._build_dustpan(spec)
        for i in range(DIRT_COUNT):
            add_free_body(
                spec,
                f"dirt_{i}",
                mujoco.mjtGeom.mjGEOM_BOX,
                [DIRT_HALF] * 3,
                DIRT_MASS,
                [0.35, 0.25, 0.15, 1],
                friction=(0.5, 0.005, 0.0001),
                condim=3,
            )

    @staticmethod
    def _build_broom(spec, head_friction: float):
        broom = spec.worldbody.add_body(name="broom")
        broom.add_freejoint(name="broom_free")
        broom.add_geom(
            name="broom_head",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=HEAD_HALF,
            mass=HEAD_MASS,
            rgba=[0.85, 0.7, 0.2, 1],
            friction=[head_friction, 0.005, 0.0001],
            priority=1,
            condim=3,
        )
        centre = np.array([0.0, 0.0, HEAD_HALF[2]]) + HANDLE_HALF[2] * HANDLE_AXIS
        half = -HANDLE_TILT / 2  # rotation about x taking +z onto HANDLE_AXIS
        broom.add_geom(
            name="broom_handle",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=HANDLE_HALF,
            pos=centre,
            quat=[np.cos(half), np.sin(half), 0.0, 0.0],
            mass=HANDLE_MASS,
            rgba=[0.3, 0.5, 0.8, 1],
            friction=[1.2, 0.02, 0.001],
            condim=6,
        )

    @staticmethod
    def _build_dustpan(spec):
        pan = spec.worldbody.add_body(name="dustpan")
        pan.add_freejoint(name="dustpan_free")
        fx, fy, fz = PAN_FLOOR_HALF
        colour = [0.2, 0.55, 0.3, 1]
        wall_z = PAN_WALL_HEIGHT / 2 - fz  # the body's origin is the floor's centre
        parts = {
            "floor": (PAN_FLOOR_HALF, [0, 0, 0]),
            "back": ([fx, PAN_WALL, PAN_WALL_HEIGHT / 2], [0, -fy - PAN_WALL, wall_z]),
            "side_l": ([PAN_WALL, fy, PAN_WALL_HEIGHT / 2], [-fx - PAN_WALL, 0, wall_z]),
            "side_r": ([PAN_WALL, fy, PAN_WALL_HEIGHT / 2], [fx + PAN_WALL, 0, wall_z]),
            "grip": (GRIP_HALF, [0, -fy - 2 * PAN_WALL - GRIP_HALF[1], GRIP_HALF[2] - fz]),
        }
        volumes = {k: np.prod(size) for k, (size, _) in parts.items()}
        total = sum(volumes.values())
        for part, (size, pos) in parts.items():
            pan.add_geom(
                name=f"dustpan_{part}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=size,
                pos=pos,
                mass=PAN_MASS * volumes[part] / total,
                rgba=colour,
                friction=[0.8, 0.005, 0.0001],
            )
        # the ramp at the mouth: a wedge from the table up to the floor's top, so that dirt
        # slides up it instead of catching on the floor's edge
        front = fy + RAMP_LENGTH
        spec.add_mesh(
            name="dustpan_ramp",
            uservert=[
                float(c)
                for x in (-fx, fx)
                for vertex in ((x, fy, -fz), (x, fy, fz), (x, front, -fz))
                for c in vertex
            ],
        )
        pan.add_geom(
            name="dustpan_ramp",
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname="dustpan_ramp",
            mass=PAN_MASS * 0.02,
            rgba=colour,
            friction=[0.8, 0.005, 0.0001],
        )

    def bind(self, model):
        super().bind(model)
        self._pan_body = model.body("dustpan").id
        self._dirt_bodies = self._body_ids[2:]
        if self.grasp_assist:
            robot = make_robot(self.robot)
            self._weld = model.equality("broom_grasp").id
            self._hand_body = model.body(robot.arms[self.sweeping_arm].tcp_frame).id
            self._broom_body = model.body("broom").id
            self._arm_index = robot.arm_names.index(self.sweeping_arm)
            self._fingers = finger_masks(model, robot, self.sweeping_arm)
            self._handle = geom_mask(model, [model.geom("broom_handle").id])

    def on_control_step(self, model, data, gripper_command):
        if not self.grasp_assist:
            return
        closed = gripper_command[self._arm_index] < 0.5
        if not closed:
            data.eq_active[self._weld] = 0
        elif not data.eq_active[self._weld] and all(
            touching(data, finger, self._handle) for finger in self._fingers
        ):
            # weld the broom where the hand holds it now: its pose in the hand's frame
            hand_rot = data.xmat[self._hand_body].reshape(3, 3)
            broom_rot = data.xmat[self._broom_body].reshape(3, 3)
            offset = data.xpos[self._broom_body] - data.xpos[self._hand_body]
            model.eq_data[self._weld, :3] = 0.0
            model.eq_data[self._weld, 3:6] = hand_rot.T @ offset
            model.eq_data[self._weld, 6:10] = matrix_to_quaternion(hand_rot.T @ broom_rot)
            model.eq_data[self._weld, 10] = 1.0
            data.eq_active[self._weld] = 1

    def place(self, model, data, rng):
        f = self.frame
        head, _ = broom_rest_pose()
        set_free_pose(model, data, "broom", f.to_world(head), f.quaternion())
        set_free_pose(
            model, data, "dustpan", f.to_world([*PAN_CENTRE, PAN_FLOOR_HALF[2]]), f.quaternion()
        )
        placed: list[np.ndarray] = []
        while len(placed) < DIRT_COUNT:
            xy = DIRT_CENTRE + rng.uniform(-DIRT_REGION_HALF, DIRT_REGION_HALF)
            if all(np.linalg.norm(xy - p) >= DIRT_MIN_SPACING for p in placed):
                placed.append(xy)
        for i, xy in enumerate(placed):
            yaw = rng.uniform(-np.pi / 4, np.pi / 4)
            set_free_pose(model, data, f"dirt_{i}", f.to_world([*xy, DIRT_HALF]), f.quaternion(yaw))

    def dirt_in_pan(self, data) -> np.ndarray:
        """[5] bool: which dirt cubes are inside the success volume on the pan."""
        pan_rot = data.xmat[self._pan_body].reshape(3, 3)
        local = (data.xpos[self._dirt_bodies] - data.xpos[self._pan_body]) @ pan_rot
        floor_top = PAN_FLOOR_HALF[2]
        inside_xy = np.all(np.abs(local[:, :2]) <= SUCCESS_HALF[:2], axis=1)
        inside_z = (local[:, 2] >= floor_top) & (local[:, 2] <= floor_top + 2 * SUCCESS_HALF[2])
        return inside_xy & inside_z

    def success(self, model, data):
        return bool(self.dirt_in_pan(data).all())
