"""aloha_lift_plate's two-handed rim grasp must survive a policy's orientation error: keyframes
a degree or two off the expert's (measured for a trained KStar: 1.3-1.5 degrees between its grasp
and lift) once made the IK flip a wrist off the ViperX's forearm-roll stop and drop the plate."""

import mujoco
import numpy as np

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng

TURN_DEGREES = 2.0
LIFT_AND_HOLDS = slice(3, 7)  # the expert's lift keyframe and its three holds


def _turned(quaternion: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    axis = rng.normal(size=3)
    turn, out = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, axis / np.linalg.norm(axis), np.deg2rad(TURN_DEGREES))
    mujoco.mju_mulQuat(out, turn, np.asarray(quaternion, float))
    return out


def test_lift_with_turned_keyframes_still_holds_the_plate():
    env = BimanualEnv("aloha_lift_plate")
    expert = make_expert(env)
    rng = np.random.default_rng(0)
    wins = 0
    for seed in range(10):
        env.reset(seed=seed)
        expert.reset(expert_rng(seed))
        plan = np.array(expert._plan)
        for keyframe in plan[LIFT_AND_HOLDS]:
            for arm in range(2):
                keyframe[8 * arm + 3 : 8 * arm + 7] = _turned(
                    keyframe[8 * arm + 3 : 8 * arm + 7], rng
                )
        env.reset(seed=seed)
        for action in plan:
            *_, terminated, _, _ = env.step(action.astype(np.float32))
            if terminated:
                wins += 1
                break
    env.close()
    assert wins >= 6  # measured 7 of 10; 3 of 10 with the IK that kept the roll on its stop
