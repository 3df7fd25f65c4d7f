"""Scene assembly: the robots' MjSpec plus table, lights and the six cameras.

Tasks add their objects to the spec this builds. One `SceneConfig` per robot layout; the values
below are this project's choices for the Panda table (RLBench's table height, 0.752 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from kstar_rl.geometry import look_at_quaternion
from kstar_rl.robots import BimanualRobot

CAMERAS: tuple[str, ...] = (
    "front",
    "overhead",
    "left_shoulder",
    "right_shoulder",
    "left_wrist",
    "right_wrist",
)
TABLE_GEOM = "table"


@dataclass(frozen=True)
class WorldCamera:
    """A fixed camera at ``eye`` looking at ``target``."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy: float = 60.0


@dataclass(frozen=True)
class MountedCamera:
    """A camera fixed to a robot body (wrist cameras); pose in that body's frame."""

    body: str
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    fovy: float = 70.0


@dataclass(frozen=True)
class SceneConfig:
    """Table, lighting and camera placement of one robot layout.

    Attributes:
        table_center: world position of the table top's centre (m).
        table_half_size: half extents of the table top in x, y (m) and its half thickness.
        table_friction: sliding friction of the table surface.
        floor_height: world z of the floor plane.
        cameras: the six cameras by name (those the robot model already has may be left out).
        shadows: cast shadows (slow with software rendering).
        multisampling: offscreen anti-aliasing samples (0 = off, fastest).
    """

    table_center: tuple[float, float, float]
    table_half_size: tuple[float, float, float]
    cameras: dict[str, WorldCamera | MountedCamera]
    table_friction: float = 0.6
    floor_height: float = 0.0
    shadows: bool = False
    multisampling: int = 0
    light_pos: tuple[float, float, float] = (0.2, 0.0, 3.0)

    @property
    def table_height(self) -> float:
        return self.table_center[2]


# Panda wrist cameras sit on the hand, 6 cm off its axis, looking along the fingers (hand +z).
_WRIST_QUAT = (0.0, 1.0, 0.0, 0.0)  # camera -z onto hand +z

PANDA_SCENE = SceneConfig(
    table_center=(0.2, 0.0, 0.752),
    table_half_size=(0.65, 0.8, 0.025),
    cameras={
        "front": WorldCamera((1.35, 0.0, 1.45), (0.15, 0.0, 0.85)),
        "overhead": WorldCamera((0.15, 0.0, 2.1), (0.15, 0.0, 0.752)),
        "left_shoulder": WorldCamera((-0.45, 0.65, 1.5), (0.25, 0.0, 0.8)),
        "right_shoulder": WorldCamera((-0.45, -0.65, 1.5), (0.25, 0.0, 0.8)),
        "left_wrist": MountedCamera("left_panda_hand", (0.06, 0.0, 0.02), _WRIST_QUAT),
        "right_wrist": MountedCamera("right_panda_hand", (0.06, 0.0, 0.02), _WRIST_QUAT),
    },
)

# ALOHA keeps gym-aloha's frame: table top at z = 0 between the arms (x = -/+0.469, y = 0.5).
# Its wrist cameras ship inside gym-aloha's arm model and are used as they are.
ALOHA_SCENE = SceneConfig(
    table_center=(0.0, 0.6, 0.0),
    table_half_size=(0.6, 0.45, 0.025),
    floor_height=-0.75,
    light_pos=(0.0, 0.6, 2.0),
    cameras={
        "front": WorldCamera((0.0, 1.45, 0.65), (0.0, 0.5, 0.05)),
        "overhead": WorldCamera((0.0, 0.6, 1.3), (0.0, 0.6, 0.0)),
        "left_shoulder": WorldCamera((-0.75, 0.05, 0.6), (0.0, 0.55, 0.05)),
        "right_shoulder": WorldCamera((0.75, 0.05, 0.6), (0.0, 0.55, 0.05)),
    },
)

SCENES: dict[str, SceneConfig] = {"panda": PANDA_SCENE, "aloha": ALOHA_SCENE}


def build_scene(robot: BimanualRobot, config: SceneConfig, resolution: int = 256) -> mujoco.MjSpec:
    """The robots on a table with lights and cameras; returns the spec for tasks to extend."""
    spec = robot.build_spec()
    spec.visual.quality.offsamples = config.multisampling
    spec.visual.global_.offwidth = max(resolution, 640)
    spec.visual.global_.offheight = max(resolution, 480)
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3, 3, 0.05],
        pos=[0, 0, config.floor_height],
        rgba=[0.3, 0.32, 0.35, 1],
    )
    cx, cy, top = config.table_center
    hx, hy, hz = config.table_half_size
    world.add_geom(
        name=TABLE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, hz],
        pos=[cx, cy, top - hz],
        rgba=[0.62, 0.5, 0.38, 1],
        friction=[config.table_friction, 0.005, 0.0001],
    )
    world.add_light(
        name="top_light",
        pos=config.light_pos,
        dir=[0, 0, -1],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=config.shadows,
        diffuse=[0.5, 0.5, 0.5],
    )
    for name in CAMERAS:
        if spec.camera(name) is not None:  # the robot's own model already has it
            continue
        camera = config.cameras.get(name)
        if camera is None:
            raise ValueError(f"scene config and robot model both lack camera {name!r}")
        if isinstance(camera, WorldCamera):
            world.add_camera(
                name=name,
                pos=camera.eye,
                quat=look_at_quaternion(camera.eye, camera.target),
                fovy=camera.fovy,
            )
        else:
            spec.body(camera.body).add_camera(
                name=name, pos=camera.pos, quat=camera.quat, fovy=camera.fovy
            )
    return spec


def geom_groups(model: mujoco.MjModel, robot: BimanualRobot) -> np.ndarray:
    """Per geom: 0 other, 1 left arm, 2 right arm, 3 table. For contact classification."""
    groups = np.zeros(model.ngeom, dtype=np.int8)
    for label, arm in enumerate(robot.arm_names, start=1):
        root = model.body(robot.arms[arm].root_body).id
        for g in range(model.ngeom):
            body = model.geom_bodyid[g]
            while body not in (root, 0):
                body = model.body_parentid[body]
            if body == root:
                groups[g] = label
    groups[model.geom(TABLE_GEOM).id] = 3
    return groups
