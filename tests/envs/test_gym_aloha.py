"""gym-aloha's tasks through `GymAlohaEnv`: the library's ALOHA kinematics is gym-aloha's, and
reset, physics, the 300-step limit and success stay gym-aloha's own."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gym_aloha.constants import ASSETS_DIR
from gym_aloha.utils import sample_box_pose, sample_insertion_pose

from kstar_rl.envs import make_torchrl_env
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.registration import make_gym_env
from kstar_rl.keys import TASK_STAGE
from kstar_rl.robots import Kinematics, make_robot
from kstar_rl.robots.aloha import ARM_ROOTS, FINGER_HALF_WIDTH, FINGER_REACH, tcp_offsets


@pytest.fixture(scope="module")
def cube_env():
    env = make_gym_env(
        "aloha_transfer_cube", cameras=("front", "overhead"), image_size=16, depth=True
    )
    yield env
    env.close()


def _gym_aloha_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(ASSETS_DIR / "bimanual_viperx_transfer_cube.xml"))


def test_library_kinematics_matches_gym_aloha_model():
    """FK of the library's ALOHA (pytorch-kinematics on its MJCF) against MuJoCo on gym-aloha's
    own scene, at random joints: every joint frame and both TCPs within 1e-5 m."""
    robot = make_robot("aloha")
    model = _gym_aloha_model()
    data = mujoco.MjData(model)
    fk = Kinematics(robot, torch.float64)
    lo, hi = robot.joint_limits.T
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(lo, hi)
        for name, value in zip(robot.joint_names, q, strict=True):
            data.qpos[model.joint(name).qposadr[0]] = value
        mujoco.mj_kinematics(model, data)
        out = fk(torch.as_tensor(q))
        anchors = [data.xanchor[model.joint(name).id] for name in robot.joint_names]
        np.testing.assert_allclose(out.joint_positions.numpy(), anchors, rtol=0, atol=1e-5)
        for k, arm in enumerate(robot.arm_names):
            body = model.body(f"{ARM_ROOTS[arm]}/gripper_link").id
            rotation = data.xmat[body].reshape(3, 3)
            tcp = data.xpos[body] + rotation @ tcp_offsets()[arm]
            np.testing.assert_allclose(out.tcp_positions[k].numpy(), tcp, rtol=0, atol=1e-5)
            np.testing.assert_allclose(out.tcp_rotations[k].numpy(), rotation, atol=1e-6)


def test_finger_constants_match_gym_aloha_meshes():
    """The experts keep the TCP `FINGER_REACH` from the table: the meshes say how far they reach."""
    model = _gym_aloha_model()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    mujoco.mj_kinematics(model, data)
    body = model.body("vx300s_right/gripper_link").id
    rotation = data.xmat[body].reshape(3, 3)
    tcp = data.xpos[body] + rotation @ tcp_offsets()["right"]
    points = []
    for side in ("left", "right"):
        geom = model.geom(f"vx300s_right/10_{side}_gripper_finger").id
        mesh = model.geom_dataid[geom]
        start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        vertices = model.mesh_vert[start : start + count]
        world = vertices @ data.geom_xmat[geom].reshape(3, 3).T + data.geom_xpos[geom]
        points.append((world - tcp) @ rotation)  # in the TCP frame: x approach, y fingers
    points = np.concatenate(points)
    assert abs(points[:, 0].max() - FINGER_REACH) < 0.002
    assert abs(np.abs(points[:, 2]).max() - FINGER_HALF_WIDTH) < 0.004


@pytest.mark.parametrize(
    ("task", "placement"),
    [
        ("aloha_transfer_cube", lambda seed: [sample_box_pose(seed)[:3]]),
        ("aloha_insertion", lambda seed: [p[:3] for p in sample_insertion_pose(seed)]),
    ],
)
def test_reset_places_objects_by_gym_aloha_from_the_seed(task, placement):
    env = make_gym_env(task)
    try:
        for seed in (0, 7):
            obs, _ = env.reset(seed=seed)
            np.testing.assert_allclose(obs["object_state"][:, :3], placement(seed), atol=1e-6)
        inner = env._aloha.unwrapped._env
        assert env.model is inner.physics.model.ptr  # gym-aloha's compiled model, stepped by it
    finally:
        env.close()


def test_success_is_gym_aloha_reward_four(cube_env):
    inner = cube_env._aloha.unwrapped._env
    _, info = cube_env.reset(seed=3)
    assert not info["success"] and inner.task.get_reward(inner.physics) < 4
    episode = rollout(cube_env, make_expert(cube_env), seed=3)
    assert episode.success and episode.infos[-1][TASK_STAGE] == 4
    assert inner.task.get_reward(inner.physics) == 4  # gym-aloha's own rule, in this state
    with pytest.raises(RuntimeError, match="reset"):
        cube_env.step(episode.actions[-1])


def test_gym_aloha_time_limit_ends_the_episode(cube_env):
    obs, _ = cube_env.reset(seed=1)
    hold = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]])
    steps, truncated = 0, False
    while not truncated:
        obs, _, terminated, truncated, info = cube_env.step(hold)
        steps += 1
        assert not terminated and steps < 25
    assert cube_env._control_steps == cube_env.control_limit == 300
    assert not info["success"]


def test_observation_renders_only_the_library_cameras(cube_env):
    obs, _ = cube_env.reset(seed=2)
    for camera in ("front", "overhead"):
        assert obs["rgb"][camera].shape == (16, 16, 3) and obs["rgb"][camera].std() > 0
        assert obs["depth"][camera].shape == (16, 16)
    inner = cube_env._aloha.unwrapped._env
    assert inner.task.get_observation(inner.physics)["images"]["top"].size == 0
    other = gym.make("gym_aloha/AlohaTransferCube-v0", disable_env_checker=True)
    try:  # the swap is this env's alone: gym-aloha's own env still renders its camera
        assert other.reset(seed=0)[0]["top"].shape == (480, 640, 3)
    finally:
        other.close()


def test_torchrl_env_reports_gym_aloha_stage():
    env = make_torchrl_env("aloha_transfer_cube")
    try:
        td = env.rollout(2)
        assert td["next", TASK_STAGE].dtype == torch.int64
        assert td["next", "success"].shape == (2,)
    finally:
        env.close()
