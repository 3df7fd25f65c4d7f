"""The observed TCP quaternion keeps its sign while the hand turns smoothly: both robots' hands
have w ~ 0 at home, where the w >= 0 convention flipped x, y, z between +-1 (twice in
handover_item_easy's seed-0 demonstration) and fed the policy a jump of 2 on a still hand."""

import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert, rollout
from kstar_rl.geometry import quaternion_to_matrix


@pytest.mark.parametrize("task", ["lift_ball", "handover_item_easy", "aloha_handover_item_easy"])
def test_tcp_quaternion_is_continuous_over_a_demonstration(task):
    env = BimanualEnv(task, record=True)
    episode = rollout(env, make_expert(env), seed=0)
    quaternions = episode.trajectory["tcp_pose"][:, :, 3:]
    assert np.abs(np.diff(quaternions, axis=0)).max() < 0.1
    # still the TCP's orientation, whichever sign
    for k, site in enumerate(env._tcp_sites):
        np.testing.assert_allclose(
            quaternion_to_matrix(env.tcp_poses()[k, 3:]),
            env.data.site_xmat[site].reshape(3, 3),
            atol=1e-6,
        )
    env.close()
