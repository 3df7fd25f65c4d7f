"""Two Franka Panda arms from example-robot-data's URDF.

The MuJoCo model attaches the URDF twice (names prefixed ``left_``/``right_``) at the base poses
of ``constants.PANDA_BASE_POSES``, with collision meshes only (MuJoCo cannot read the visual
.dae files). PlaCo and pytorch-kinematics load one generated bimanual URDF: both arms under a
``world`` link with the same prefixes, geometry and
``<dynamics>`` stripped (kinematics only; loads in ms).
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from functools import cache

import mujoco
import numpy as np

from kstar_rl.robots.assets import panda_description_dir, write_cached
from kstar_rl.robots.constants import (
    ARMS,
    PANDA_ARM_ARMATURE,
    PANDA_ARM_KP,
    PANDA_ARM_KV,
    PANDA_BASE_POSES,
    PANDA_FINGER_KP,
    PANDA_FINGER_KV,
    PANDA_WORKSPACE,
)
from kstar_rl.robots.description import (
    BimanualRobot,
    add_position_actuator,
    add_tcp_site,
    joints_under,
)

ROOT_LINK = "panda_link0"
TCP_LINK = "panda_hand_tcp"
HOME_STATE = "default"  # the SRDF group_state used as the home posture


@cache
def _arm_urdf() -> ET.Element:
    return ET.parse(panda_description_dir() / "urdf" / "panda.urdf").getroot()


def _prefix(arm: str) -> str:
    return f"{arm}_"


def _effort_limits() -> dict[str, float]:
    return {
        j.get("name"): float(j.find("limit").get("effort"))
        for j in _arm_urdf().iter("joint")
        if j.find("limit") is not None
    }


def _home() -> dict[str, float]:
    """The SRDF's ``default`` group state, for both arms."""
    srdf = ET.parse(panda_description_dir() / "srdf" / "panda.srdf").getroot()
    for state in srdf.iter("group_state"):
        if state.get("name") == HOME_STATE:
            values = {j.get("name"): float(j.get("value")) for j in state.iter("joint")}
            return {_prefix(arm) + n: v for arm in ARMS for n, v in values.items()}
    raise ValueError(f"panda.srdf has no group_state {HOME_STATE!r}")


def _mujoco_arm_spec(assets: dict[str, bytes]) -> mujoco.MjSpec:
    urdf = copy.deepcopy(_arm_urdf())
    extension = ET.SubElement(urdf, "mujoco")
    ET.SubElement(extension, "compiler", strippath="true", fusestatic="false", discardvisual="true")
    return mujoco.MjSpec.from_string(ET.tostring(urdf, encoding="unicode"), assets=assets)


def build_panda_spec() -> mujoco.MjSpec:
    """MjSpec of both Panda arms alone, with position actuators and TCP sites."""
    mesh_dir = panda_description_dir() / "meshes" / "collision"
    assets = {p.name: p.read_bytes() for p in mesh_dir.glob("*.stl")}
    spec = mujoco.MjSpec()
    spec.modelname = "bimanual_panda"
    spec.assets = assets
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    efforts = _effort_limits()
    for arm in ARMS:
        pose = PANDA_BASE_POSES[arm]
        frame = spec.worldbody.add_frame(pos=pose.position, quat=pose.quaternion())
        frame.attach_body(_mujoco_arm_spec(assets).worldbody.first_body(), _prefix(arm), "")
    model = spec.compile()
    for arm in ARMS:
        p = _prefix(arm)
        arm_joints, finger_joints = joints_under(model, p + ROOT_LINK)
        gains = list(zip(PANDA_ARM_KP, PANDA_ARM_KV, strict=True))
        gains += [(PANDA_FINGER_KP, PANDA_FINGER_KV)] * len(finger_joints)
        for name, (kp, kv) in zip(arm_joints + finger_joints, gains, strict=True):
            effort = efforts[name.removeprefix(p)]
            add_position_actuator(spec, name, kp, kv, model.joint(name).range, (-effort, effort))
        for name in arm_joints:
            spec.joint(name).armature = PANDA_ARM_ARMATURE
        add_tcp_site(spec, arm, p + TCP_LINK)
    return spec


def bimanual_urdf() -> str:
    """One URDF with both arms under a ``world`` link, geometry stripped (for IK and FK)."""
    robot = ET.Element("robot", name="bimanual_panda")
    ET.SubElement(robot, "link", name="world")
    for arm in ARMS:
        p = _prefix(arm)
        pose = PANDA_BASE_POSES[arm]
        mount = ET.SubElement(robot, "joint", name=f"{p}base_joint", type="fixed")
        ET.SubElement(mount, "parent", link="world")
        ET.SubElement(mount, "child", link=p + ROOT_LINK)
        ET.SubElement(
            mount,
            "origin",
            xyz=" ".join(repr(float(v)) for v in pose.position),
            rpy=f"0 0 {float(pose.yaw)!r}",
        )
        for element in _arm_urdf():
            if element.tag not in ("link", "joint"):
                continue
            element = copy.deepcopy(element)
            element.set("name", p + element.get("name"))
            for unused in [*element.findall("visual"), *element.findall("collision")]:
                element.remove(unused)
            for unused in element.findall("dynamics"):
                element.remove(unused)
            for tag in ("parent", "child"):
                child = element.find(tag)
                if child is not None:
                    child.set("link", p + child.get("link"))
            mimic = element.find("mimic")
            if mimic is not None:
                mimic.set("joint", p + mimic.get("joint"))
            robot.append(element)
    ET.indent(robot)
    return ET.tostring(robot, encoding="unicode")


def make_panda() -> BimanualRobot:
    """Two Franka Panda arms with grippers (example-robot-data)."""
    return BimanualRobot(
        name="panda",
        build_spec=build_panda_spec,
        arm_roots={arm: _prefix(arm) + ROOT_LINK for arm in ARMS},
        tcp_frames={arm: _prefix(arm) + TCP_LINK for arm in ARMS},
        base_poses=PANDA_BASE_POSES,
        home=_home(),
        description_path=write_cached("bimanual_panda", ".urdf", bimanual_urdf()),
        description_format="urdf",
        workspace=np.asarray(PANDA_WORKSPACE),
        tcp_axes=(2, 1),  # panda_hand_tcp: z out of the fingers, fingers slide along y
    )
