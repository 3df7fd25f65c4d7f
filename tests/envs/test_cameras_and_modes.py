import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv, CameraConfig
from kstar_rl.envs.scene import CAMERAS


def test_all_cameras_rgb_depth_points():
    env = BimanualEnv("lift_ball", cameras=CAMERAS, image_size=32, depth=True, points=True)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    for name in CAMERAS:
        assert obs["rgb"][name].shape == (32, 32, 3) and obs["rgb"][name].dtype == np.uint8
        assert obs["depth"][name].shape == (32, 32)
        assert obs["points"][name].shape == (32, 32, 3)
        assert obs["rgb"][name].std() > 0
    env.close()


def test_point_cloud_lands_on_the_table_and_ball():
    """Overhead points: table pixels at the table height, the ball's top ~0.30 m above it."""
    env = BimanualEnv("lift_ball", cameras=("overhead",), image_size=64, points=True)
    obs, _ = env.reset(seed=0)
    points = obs["points"]["overhead"].reshape(-1, 3)
    table = env.task.table_height
    ball = obs["object_state"][0, :3]
    on_ball = np.linalg.norm(points - ball, axis=1) < 0.16
    assert on_ball.sum() > 20
    # points on the ball lie on its surface
    np.testing.assert_allclose(np.linalg.norm(points[on_ball] - ball, axis=1), 0.15, atol=0.01)
    near_table = np.abs(points[:, 2] - table) < 0.005
    assert near_table.mean() > 0.3
    env.close()


def test_unknown_camera_is_an_error():
    with pytest.raises(ValueError, match="unknown camera"):
        CameraConfig(("top",))


def test_joint_mode_tracks_targets():
    env = BimanualEnv("lift_ball", action_mode="joint")
    obs, _ = env.reset(seed=0)
    target = obs["joint_pos"].astype(float) + 0.1
    action = np.concatenate([target, [0.0, 1.0]])
    for _ in range(40):
        obs, _, _, _, info = env.step(action)
    np.testing.assert_allclose(obs["joint_pos"], target, atol=0.03)
    assert obs["gripper"][0] < 0.1 and obs["gripper"][1] > 0.9
    assert info["physics_steps"] == env.controller.substeps
    env.close()


def test_joint_mode_clips_to_limits():
    env = BimanualEnv("lift_ball", action_mode="joint")
    env.reset(seed=0)
    action = np.concatenate([env.robot.joint_limits[:, 1] + 1.0, [1.0, 1.0]])
    joints, _, clipped = env.parse_joint_action(action)
    assert clipped
    np.testing.assert_array_equal(joints, env.robot.joint_limits[:, 1])
    env.close()


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    for mode in ("keyframe", "joint"):
        env = BimanualEnv("lift_ball", action_mode=mode, cameras=("front",), image_size=16)
        check_env(env, skip_render_check=True)
        env.close()


def test_render_and_recorded_images():
    env = BimanualEnv(
        "handover_item_easy",
        cameras=("left_wrist",),
        image_size=24,
        record=True,
        render_mode="rgb_array",
    )
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.std() > 0
    action = np.concatenate([obs["tcp_pose"][0], [0.0], obs["tcp_pose"][1], [1.0]])
    env.step(action)
    traj = env.dense_trajectory()
    assert traj["rgb/left_wrist"].shape[1:] == (24, 24, 3)
    assert len(traj["rgb/left_wrist"]) == len(traj["time"])
    # the closing command is recorded, and the measured left gripper closes
    assert traj["gripper_command"][-1].tolist() == [0.0, 1.0]
    assert traj["gripper"][-1, 0] < 0.2
    env.close()
