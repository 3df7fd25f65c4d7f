"""Varied start postures and IK postures: off by default, seeded, the scene unchanged."""

import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.keys import JOINT_POS, OBJECT_STATE


@pytest.fixture(scope="module")
def envs():
    made = {
        "default": BimanualEnv("lift_ball"),
        "start": BimanualEnv("lift_ball", task_options={"start_posture": 0.3}),
        "ik": BimanualEnv("lift_ball", record=True, task_options={"ik_posture": 0.3}),
    }
    yield made
    for env in made.values():
        env.close()


def test_start_postures_vary_by_seed_within_limits_and_leave_the_scene_alone(envs, panda):
    default, _ = envs["default"].reset(seed=3)
    first, _ = envs["start"].reset(seed=3)
    again, _ = envs["start"].reset(seed=3)
    other, _ = envs["start"].reset(seed=4)
    np.testing.assert_allclose(default[JOINT_POS], panda.home, atol=0.03)
    assert np.abs(first[JOINT_POS] - panda.home).max() > 0.1
    np.testing.assert_array_equal(first[JOINT_POS], again[JOINT_POS])  # seeded
    assert np.abs(first[JOINT_POS] - other[JOINT_POS]).max() > 0.05
    low, high = np.asarray(panda.joint_limits).T
    assert np.all(first[JOINT_POS] >= low - 1e-3) and np.all(first[JOINT_POS] <= high + 1e-3)
    np.testing.assert_allclose(first[OBJECT_STATE], default[OBJECT_STATE], atol=1e-3)


def test_ik_postures_reach_one_hand_pose_through_other_arm_configurations(envs):
    env = envs["ik"]
    reached = []
    for seed in (0, 2):
        env.reset(seed=0)  # one scene: the same first keyframe
        env.ik_posture = env.task.arm_variation.draw(np.random.default_rng(seed), env.robot)[1]
        action = make_expert(env).plan(np.random.default_rng(0))[0]
        observation, *_ = env.step(action)
        reached.append(observation)
    tcp = [o["tcp_pose"][:, :3] for o in reached]
    np.testing.assert_allclose(tcp[0], tcp[1], atol=0.01)  # the same hands
    assert np.abs(reached[0][JOINT_POS] - reached[1][JOINT_POS]).max() > 0.1  # other arms


def test_the_expert_still_solves_the_task_from_varied_postures(envs):
    successes = [
        rollout(envs["start"], make_expert(envs["start"]), seed).success for seed in range(3)
    ]
    assert sum(successes) >= 2


def test_bad_variation_options_are_refused_by_name():
    with pytest.raises(ValueError, match="start_posture must be a finite number of radians >= 0"):
        BimanualEnv("lift_ball", task_options={"start_posture": -1})
    with pytest.raises(ValueError, match="no option 'start_postures'"):
        BimanualEnv("lift_ball", task_options={"start_postures": 0.3})
