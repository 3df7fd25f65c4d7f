"""push_box's first keyframe takes both hands from home to above the box's -y face, the left
hand under the right forearm. Small errors in that pose (a policy's) must not jam the arms,
or every episode after them starts from a tangle the demonstrations rarely show."""

import numpy as np

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng

POSITION_NOISE = 0.005  # m, per coordinate: a trained policy's keyframe error
REACHED = 0.03  # m


def test_perturbed_approach_keyframes_are_reached():
    env = BimanualEnv("push_box")
    expert = make_expert(env)
    rng = np.random.default_rng(0)
    missed = []
    for seed in range(8):
        observation, _ = env.reset(seed=seed)
        expert.reset(expert_rng(seed))
        action = expert.act(observation).reshape(2, 8)
        for _ in range(2):
            perturbed = action.copy()
            perturbed[:, :3] += rng.normal(0.0, POSITION_NOISE, (2, 3))
            env.reset(seed=seed)
            observation, *_ = env.step(perturbed.reshape(-1))
            error = np.linalg.norm(observation["tcp_pose"][:, :3] - perturbed[:, :3], axis=1)
            if error.max() > REACHED:
                missed.append((seed, error.round(3).tolist()))
    env.close()
    assert len(missed) <= 1, f"approach keyframes missed by > {REACHED} m: {missed}"
