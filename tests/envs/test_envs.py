"""The contract every registered task keeps (one parametrised suite over all tasks), whatever
env class runs it (`BimanualEnv`, or `GymAlohaEnv` for gym-aloha's tasks)."""

import gymnasium as gym
import numpy as np
import pytest

import kstar_rl.envs  # noqa: F401  (registers the ids)
from kstar_rl.envs import TASKS, env_id
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.envs.registration import make_gym_env

TASK_NAMES = sorted(TASKS)


@pytest.fixture(scope="module", params=TASK_NAMES)
def env(request):
    env = make_gym_env(request.param)
    yield env
    env.close()


def test_registered_and_makeable():
    for name in TASK_NAMES:
        made = gym.make(env_id(name))
        assert made.unwrapped.task.name == name
        made.close()


def test_spaces_and_reset(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert set(info) >= {"success", "ik_failure", "self_collision", "physics_steps"}
    assert not info["success"]
    n = env.robot.n_joints
    assert obs["joint_pos"].shape == (n,)
    assert obs["tcp_pose"].shape == (2, 7)
    np.testing.assert_allclose(np.linalg.norm(obs["tcp_pose"][:, 3:], axis=1), 1, atol=1e-5)
    assert "rgb" not in obs  # nothing rendered unless asked


def test_objects_rest_on_the_table_after_reset(env):
    obs, _ = env.reset(seed=1)
    assert np.all(obs["object_state"][:, 2] > env.task.table_height)
    # objects are at rest: the reset settled them
    assert np.abs(env.data.qvel).max() < 0.05


def test_same_seed_same_rollout(env):
    def run():
        obs, _ = env.reset(seed=3)
        action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]])
        action[2] += 0.05
        action[10] += 0.05
        out = [env.step(action)[0] for _ in range(2)]
        return obs, out

    (a0, a), (b0, b) = run(), run()
    for key in a0:
        np.testing.assert_array_equal(a0[key], b0[key])
    for x, y in zip(a, b, strict=True):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])


def test_different_seeds_differ(env):
    a, _ = env.reset(seed=10)
    b, _ = env.reset(seed=11)
    assert not np.allclose(a["object_state"], b["object_state"])


def test_holding_still_keyframe_keeps_the_robot(env):
    obs, _ = env.reset(seed=4)
    action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]])
    obs2, _, _, _, info = env.step(action)
    assert not info["ik_failure"].any()
    np.testing.assert_allclose(obs2["tcp_pose"][:, :3], obs["tcp_pose"][:, :3], atol=0.01)
    assert info["physics_steps"] > 0


def test_unreachable_arm_stays_and_is_reported(env):
    obs, _ = env.reset(seed=5)
    action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]]).astype(float)
    lo, hi = env.robot.workspace
    # the right arm's target: the workspace corner farthest from its base, at the bottom
    base = np.asarray(env.robot.arms["right"].base_pose.position)
    corners = [(x, y) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
    x, y = max(corners, key=lambda c: np.hypot(c[0] - base[0], c[1] - base[1]))
    action[8:15] = [x, y, lo[2], 0.0, 0.0, 1.0, 0.0]
    joints_before = obs["joint_pos"].copy()
    obs2, _, _, _, info = env.step(action)
    assert info["ik_failure"].tolist() == [False, True]
    right = env.robot.arm_slice("right")
    np.testing.assert_allclose(obs2["joint_pos"][right], joints_before[right], atol=0.02)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda a: a.__setitem__(0, np.nan), "finite"),
        (lambda a: a.__setitem__(slice(3, 7), 0.0), "non-zero quaternion"),
    ],
)
def test_bad_actions_raise(env, mutate, match):
    obs, _ = env.reset(seed=6)
    action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]]).astype(float)
    mutate(action)
    with pytest.raises(ValueError, match=match):
        env.step(action)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_out_of_workspace_is_clipped_and_flagged(env):
    obs, _ = env.reset(seed=7)
    action = np.concatenate([obs["tcp_pose"][0], [1.0], obs["tcp_pose"][1], [1.0]]).astype(float)
    action[0] = 50.0
    targets, _, clipped = env.parse_keyframe(action)
    assert clipped and targets["left"][0][0] == env.robot.workspace[1, 0]
    # a non-unit quaternion is normalised
    action[3:7] *= 3
    targets, _, _ = env.parse_keyframe(action)
    np.testing.assert_allclose(np.linalg.norm(targets["left"][1]), 1.0)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_solves_seeded_episode(task):
    env = make_gym_env(task, record=True)
    episode = rollout(env, make_expert(env), seed=0)
    assert episode.success
    traj = episode.trajectory
    assert len(traj["keyframe_ends"]) == episode.keyframe_steps
    assert traj["joint_pos"].shape[0] == traj["keyframe_ends"][-1] + 1
    assert np.all(np.diff(traj["time"]) > 0)
    env.close()


@pytest.mark.parametrize(
    ("episodes", "wins_needed"), [(6, 6), pytest.param(40, 38, marks=pytest.mark.slow)]
)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_success_rate(task, episodes, wins_needed):
    """Seeded episodes from 100 on: 6, all won, by default; 40 in ``make test-all``
    (bench/experts.py runs 100 for docs/tasks.md)."""
    env = make_gym_env(task)
    expert = make_expert(env)
    wins = sum(rollout(env, expert, seed).success for seed in range(100, 100 + episodes))
    env.close()
    assert wins >= wins_needed
