"""Two ViperX 300s arms (ALOHA) from gym-aloha's MJCF (the ``aloha`` extra).

The MuJoCo model is gym-aloha's bimanual scene with the table, cube, cameras and lights
removed: the arms keep gym-aloha's frame, base poses and tuned position actuators. The TCP is a
body added on each ``gripper_link`` between the two finger pads. PlaCo and pytorch-kinematics
load a generated, geometry-free MJCF with both arms under one root body (PlaCo reads only the
first world body and ignores ``<include>``).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from functools import cache

import mujoco
import numpy as np

from kstar_rl.robots.assets import aloha_assets_dir, write_cached
from kstar_rl.robots.constants import ALOHA_WORKSPACE, ARMS, BasePose
from kstar_rl.robots.description import BimanualRobot, add_tcp_site, joints_under

SOURCE_SCENE = "bimanual_viperx_transfer_cube.xml"
ARM_ROOTS = {"left": "vx300s_left", "right": "vx300s_right"}
KINEMATIC_ROOT = "aloha_root"
# the ViperX finger plates (gym-aloha's meshes) about the TCP: the fingertips reach this far
# past it along the approach, and the plates this far either side across the fingers (m)
FINGER_REACH = 0.06
FINGER_HALF_WIDTH = 0.03


def _tcp_body(arm: str) -> str:
    return f"{ARM_ROOTS[arm]}/tcp"


def _source_spec() -> mujoco.MjSpec:
    return mujoco.MjSpec.from_file(str(aloha_assets_dir() / SOURCE_SCENE))


@cache
def _scene_facts() -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Home angles (the scene's keyframe) and each arm's TCP offset in its gripper_link frame.

    The TCP is the midpoint of the two finger-pad geoms at the home pose.
    """
    spec = _source_spec()
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    home, offsets = {}, {}
    for arm, root in ARM_ROOTS.items():
        joints, _ = joints_under(model, root)
        home.update({j: float(data.qpos[model.joint(j).qposadr[0]]) for j in joints})
        gripper = model.body(f"{root}/gripper_link").id
        pads = [
            g
            for g in range(model.ngeom)
            if model.geom(g).name.startswith(f"{root}/10_") and "finger" in model.geom(g).name
        ]
        if len(pads) != 2:
            raise ValueError(f"expected two finger pads on {root}, found {len(pads)}")
        rotation = data.xmat[gripper].reshape(3, 3)
        centre = data.geom_xpos[pads].mean(axis=0)
        offsets[arm] = rotation.T @ (centre - data.xpos[gripper])
    return home, offsets


def tcp_offsets() -> dict[str, np.ndarray]:
    """Per arm, the TCP's position in its ``gripper_link`` frame (m); the TCP body has the
    gripper link's orientation."""
    return _scene_facts()[1]


def build_aloha_spec() -> mujoco.MjSpec:
    """MjSpec of the two ViperX arms alone, with gym-aloha's actuators and TCP bodies/sites."""
    spec = _source_spec()
    spec.modelname = "bimanual_aloha"
    # gym-aloha takes inertia only from geom groups 4-5, so objects that scenes add (group 0)
    # would be massless; every moving arm body has an explicit <inertial>, so only the static
    # arm roots change.
    spec.compiler.inertiagrouprange = [0, 5]
    keep = set(ARM_ROOTS.values())
    for body in list(spec.worldbody.bodies):
        if body.name not in keep:
            spec.delete(body)
    for element in [*spec.worldbody.cameras, *spec.worldbody.lights, *spec.keys]:
        spec.delete(element)
    for mesh in list(spec.meshes):
        if not mesh.name.startswith("vx300s_"):
            spec.delete(mesh)
    _, offsets = _scene_facts()
    for arm, root in ARM_ROOTS.items():
        spec.body(f"{root}/gripper_link").add_body(name=_tcp_body(arm), pos=offsets[arm])
        add_tcp_site(spec, arm, _tcp_body(arm))
    return spec


def kinematic_mjcf() -> str:
    """Geometry-free MJCF of both arms under one root body, for PlaCo and pytorch-kinematics."""
    spec = build_aloha_spec()
    for element in [*spec.geoms, *spec.sites, *spec.meshes, *spec.actuators]:
        spec.delete(element)
    spec.compile()
    root = ET.fromstring(spec.to_xml())
    worldbody = root.find("worldbody")
    holder = ET.Element("body", name=KINEMATIC_ROOT)
    for body in worldbody.findall("body"):
        worldbody.remove(body)
        holder.append(body)
    worldbody.append(holder)
    for tag in ("size", "visual", "actuator", "keyframe", "asset"):
        for element in root.findall(tag):
            root.remove(element)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def make_aloha() -> BimanualRobot:
    """Two ViperX 300s arms in gym-aloha's ALOHA layout."""
    home, _ = _scene_facts()
    model = build_aloha_spec().compile()
    base_poses = {}
    for arm, root in ARM_ROOTS.items():
        body = model.body(root)
        quat = body.quat
        base_poses[arm] = BasePose(
            tuple(float(v) for v in body.pos), float(2 * np.arctan2(quat[3], quat[0]))
        )
    return BimanualRobot(
        name="aloha",
        build_spec=build_aloha_spec,
        arm_roots=ARM_ROOTS,
        tcp_frames={arm: _tcp_body(arm) for arm in ARMS},
        base_poses=base_poses,
        home=home,
        description_path=write_cached("bimanual_aloha", ".xml", kinematic_mjcf()),
        description_format="mjcf",
        workspace=np.asarray(ALOHA_WORKSPACE),
        tcp_axes=(0, 1),  # gripper_link: x out of the jaws, fingers slide along y
    )
