"""The joint head's angles reach the controller's IK through the action (`IKPostureInAction`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.envs import BimanualEnv, IKPostureInAction
from kstar_rl.evaluation import policy_env
from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser


def test_posture_in_the_action_seeds_the_ik_of_that_step():
    env = IKPostureInAction(BimanualEnv("lift_ball"))
    base = env.unwrapped
    observation, _ = env.reset(seed=0)
    keyframe = np.concatenate([observation["tcp_pose"], np.ones((2, 1))], axis=1).reshape(-1)
    posture = base.robot.home.copy()
    posture[2] = 0.6  # a turned elbow: the redundant Panda can hold the same TCP with it
    no_posture = np.full(base.robot.n_joints, np.nan)
    env.step(np.concatenate([keyframe, no_posture]))
    assert base.ik_posture is None  # NaN: seed from the current joints
    unpulled = base.controller.joint_positions()[2]
    observation, *_ = env.step(np.concatenate([keyframe, posture]))
    np.testing.assert_allclose(base.ik_posture, posture)
    # the elbow turned toward the posture's while the TCP stayed put
    turned = base.controller.joint_positions()[2]
    assert turned - unpulled > 0.05, (unpulled, turned)
    np.testing.assert_allclose(
        observation["tcp_pose"][:, :3], keyframe.reshape(2, 8)[:, :3], atol=5e-3
    )
    with pytest.raises(ValueError, match="keyframe 16 \\+ posture"):
        env.step(keyframe)
    env.close()


@pytest.mark.parametrize("kinematics", [True, False])
def test_actor_hands_its_predicted_joints_to_the_env(kinematics):
    torch.manual_seed(0)
    config = KStarConfig.cpu(use_kinematics=kinematics, use_graph=kinematics)
    actor = KStarActor(KStarDiffuser(config).eval(), steps=2, posture_in_action=True)
    env = policy_env("lift_ball", history=2, wrappers=[IKPostureInAction], max_episode_steps=2)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = actor(env.reset())
        assert td["action"].shape == (16 + 14,) == (actor.action_dim,)
        env.step(td)
    base = env.base_env._env.unwrapped
    if kinematics:
        predicted = td["predicted_joint_pos"][0].double().numpy()
        np.testing.assert_allclose(base.ik_posture, predicted, rtol=1e-6)
    else:
        assert base.ik_posture is None
    env.close()
