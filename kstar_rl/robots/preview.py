"""A quick offscreen picture of a robot: floor, light and a camera around the robots alone.

For inspecting descriptions and configurations (the task scenes of ``kstar_rl.envs`` have their
own cameras). Rendering needs an OpenGL backend: ``MUJOCO_GL=egl`` on a headless machine.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.geometry import look_at_quaternion
from kstar_rl.robots.description import BimanualRobot

ROBOT_RGBA = (0.85, 0.85, 0.88, 1.0)
FLOOR_RGBA = (0.35, 0.38, 0.42, 1.0)


def preview_spec(robot: BimanualRobot) -> mujoco.MjSpec:
    """The robots alone plus a floor at the bases' height, a light and a ``preview`` camera."""
    spec = robot.build_spec()
    for geom in spec.geoms:
        geom.rgba = ROBOT_RGBA
    bases = np.array([arm.base_pose.position for arm in robot.arms.values()])
    centre = bases.mean(axis=0)
    spec.worldbody.add_geom(
        name="preview_floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2, 2, 0.01],
        pos=[centre[0], centre[1], bases[:, 2].min()],
        rgba=FLOOR_RGBA,
        contype=0,
        conaffinity=0,
    )
    spec.worldbody.add_light(pos=[centre[0], centre[1], centre[2] + 2.5], dir=[0, 0, -1])
    lo, hi = robot.workspace
    look_at = (lo + hi) / 2
    eye = look_at + np.array([1.6, -1.1, 0.7]) * np.linalg.norm(hi - lo) / 1.7
    spec.worldbody.add_camera(
        name="preview", pos=eye, quat=look_at_quaternion(eye, look_at), fovy=45
    )
    return spec


def render_robot(
    robot: BimanualRobot,
    joints: np.ndarray | None = None,
    width: int = 640,
    height: int = 480,
) -> np.ndarray:
    """``[height, width, 3]`` uint8 picture of ``robot`` at ``joints`` (default: home)."""
    spec = preview_spec(robot)
    spec.visual.quality.offsamples = 4
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    model = spec.compile()
    data = mujoco.MjData(model)
    data.qpos[:] = robot.home_qpos(model)
    if joints is not None:
        joints = np.asarray(joints, dtype=np.float64)
        if joints.shape != (robot.n_joints,):
            raise ValueError(f"joints must have shape ({robot.n_joints},), got {joints.shape}")
        for name, value in zip(robot.joint_names, joints, strict=True):
            data.qpos[model.joint(name).qposadr[0]] = value
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, height=height, width=width)
    try:
        renderer.update_scene(data, camera="preview")
        return renderer.render().copy()
    finally:
        renderer.close()
