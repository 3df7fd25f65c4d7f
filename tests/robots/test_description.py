import importlib

import mujoco
import numpy as np
import pytest

from kstar_rl.robots import ARMS, MissingRobotAssetsError, make_robot
from kstar_rl.robots.constants import PANDA_BASE_POSES

EXPECTED_JOINTS = {"panda": 14, "aloha": 12}


def test_arms_joints_and_limits(robot):
    assert robot.arm_names == ARMS
    assert robot.n_joints == EXPECTED_JOINTS[robot.name]
    per_arm = robot.n_joints // 2
    for arm in ARMS:
        assert len(robot.arms[arm].joint_names) == per_arm
        assert len(robot.arms[arm].gripper_joint_names) == 2
        assert robot.joint_names[robot.arm_slice(arm)] == robot.arms[arm].joint_names
    lo, hi = robot.joint_limits.T
    assert np.all(lo < hi)
    assert np.all((robot.home >= lo) & (robot.home <= hi))


def test_joint_names_match_description_file(robot):
    text = robot.description_path.read_text()
    for name in robot.joint_names + tuple(a.tcp_frame for a in robot.arms.values()):
        assert f'"{name}"' in text


def test_gripper_range_open_is_wider(robot):
    for arm in ARMS:
        closed, opened = robot.gripper_range(arm)
        assert np.all(np.abs(opened) > np.abs(closed))
        np.testing.assert_allclose(robot.gripper_positions(arm, 0.0), closed)
        np.testing.assert_allclose(robot.gripper_positions(arm, 1.0), opened)
    with pytest.raises(ValueError, match="opening"):
        robot.gripper_positions("left", 1.5)


def test_model_has_position_actuators_and_tcp_sites(robot):
    model = robot.model
    actuated = {model.joint(model.actuator_trnid[i, 0]).name for i in range(model.nu)}
    for arm in robot.arms.values():
        assert set(arm.joint_names) | set(arm.gripper_joint_names) <= actuated
        assert model.site(f"{arm.name}_tcp").id >= 0
    # a position servo: bias = -kp * q
    assert np.allclose(model.actuator_biasprm[:, 1], -model.actuator_gainprm[:, 0])


def test_home_posture_is_held_under_gravity(robot):
    """The servos hold the home pose: the model is physically usable as it is."""
    model = robot.model
    data = mujoco.MjData(model)
    data.qpos[:] = robot.home_qpos()
    data.ctrl[:] = data.qpos[model.jnt_qposadr[model.actuator_trnid[:, 0]]]
    for _ in range(500):
        mujoco.mj_step(model, data)
    qadr = [model.joint(j).qposadr[0] for j in robot.joint_names]
    assert np.abs(data.qpos[qadr] - robot.home).max() < 0.03


def test_panda_bases_are_where_recorded(panda):
    model = panda.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    for arm in ARMS:
        np.testing.assert_allclose(
            data.xpos[model.body(panda.arms[arm].root_body).id], PANDA_BASE_POSES[arm].position
        )
    # right arm on the -y side, left on +y (tasks.md)
    assert PANDA_BASE_POSES["left"].position[1] > 0 > PANDA_BASE_POSES["right"].position[1]


def test_build_spec_returns_independent_specs(panda):
    a, b = panda.build_spec(), panda.build_spec()
    a.worldbody.add_body(name="extra")
    assert b.compile().nbody == panda.model.nbody


def test_unknown_robot():
    with pytest.raises(ValueError, match="unknown robot 'ur5'"):
        make_robot("ur5")


def test_missing_aloha_extra_says_how_to_install(monkeypatch):
    assets = importlib.import_module("kstar_rl.robots.assets")
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        assets.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "gym_aloha" else real_find_spec(name, *a),
    )
    with pytest.raises(MissingRobotAssetsError, match=r"kstar-rl\[aloha\]"):
        assets.aloha_assets_dir()
