"""push_box's transit from home: the right hand swings out, the left hand goes under the right
arm to its approach pose, then the right hand to its own. Small errors in those poses (a
policy's) must neither jam the arms nor make them touch, or every episode after them starts
from a tangle the demonstrations never show."""

import numpy as np

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng

POSITION_NOISE = 0.005  # m, per coordinate: a trained policy's keyframe error
REACHED = 0.03  # m
TRANSIT_KEYFRAMES = 3


def test_perturbed_transit_keyframes_are_reached_without_arm_contact():
    env = BimanualEnv("push_box")
    expert = make_expert(env)
    rng = np.random.default_rng(0)
    missed, touched = [], []
    for seed in range(6):
        observation, _ = env.reset(seed=seed)
        expert.reset(expert_rng(seed))
        for k in range(TRANSIT_KEYFRAMES):
            action = expert.act(observation).reshape(2, 8)
            action[:, :3] += rng.normal(0.0, POSITION_NOISE, (2, 3))
            observation, _, _, _, info = env.step(action.reshape(-1))
            error = np.linalg.norm(observation["tcp_pose"][:, :3] - action[:, :3], axis=1)
            if error.max() > REACHED:
                missed.append((seed, k, error.round(3).tolist()))
            if info["self_collision"]:
                touched.append((seed, k))
    env.close()
    assert len(missed) <= 1, f"transit keyframes missed by > {REACHED} m: {missed}"
    assert not touched, f"arms touched during the transit (seed, keyframe): {touched}"
