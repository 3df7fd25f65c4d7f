"""pick_laptop's success means the laptop is held and left the block: a lid opened on a laptop
still lying there raises the lid's centre past RLBench's 1.2 cm threshold, and must not count;
nor must a laptop raised by a finger that bumps it without holding it."""

import mujoco
import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import rollout


@pytest.fixture(scope="module")
def env():
    env = BimanualEnv("pick_laptop")
    yield env
    env.close()


def _laptop_pose(env):
    address = env.model.jnt_qposadr[env.model.joint("laptop_free").id]
    return address, env.data.qpos[address : address + 7].copy()


def test_a_laptop_at_rest_is_not_lifted(env):
    env.reset(seed=0)
    assert not env.task.lifted(env.data)
    assert not env.task.success(env.model, env.data)


@pytest.mark.parametrize("opening", [0.1, 0.3, 1.0])
def test_an_opened_lid_is_not_a_lift(env, opening):
    env.reset(seed=0)
    env.data.qpos[env.task._hinge_qpos] = opening
    mujoco.mj_forward(env.model, env.data)
    lid = env.data.geom_xpos[env.model.geom("laptop_lid").id, 2]
    assert lid >= env.task.rest_height + 0.012  # the lid alone would pass RLBench's test
    assert not env.task.lifted(env.data)


@pytest.mark.parametrize("raise_by, lifted", [(0.005, False), (0.02, True)])
def test_the_closed_laptop_raised_off_the_block(env, raise_by, lifted):
    env.reset(seed=0)
    address, pose = _laptop_pose(env)
    env.data.qpos[address + 2] = pose[2] + raise_by
    mujoco.mj_forward(env.model, env.data)
    assert env.task.lifted(env.data) is lifted


def test_tilted_up_by_its_front_corner_counts(env):
    """The expert's lift: the laptop pivots on its back edge, front raised 8 degrees."""
    env.reset(seed=0)
    address, pose = _laptop_pose(env)
    frame = env.task.frame
    tilt = np.deg2rad(8.0)
    # rotate about the task's y axis through the back edge (the robots are on -x)
    axis = frame.direction([0.0, 1.0, 0.0])
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, axis, tilt)
    centre = pose[:3]
    back_edge = centre + frame.direction([1.0, 0.0, 0.0]) * 0.1265
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, quat)
    new_centre = back_edge + rotation.reshape(3, 3) @ (centre - back_edge)
    new_quat = np.zeros(4)
    mujoco.mju_mulQuat(new_quat, quat, pose[3:])
    env.data.qpos[address : address + 3] = new_centre
    env.data.qpos[address + 3 : address + 7] = new_quat
    mujoco.mj_forward(env.model, env.data)
    assert env.task.lifted(env.data)
    # no hand holds it: a corner bumped up by a finger sliding under it is no pick
    assert not env.task.held(env.data)
    assert not env.task.success(env.model, env.data)


# seeds 2, 3, 33: the push turned the laptop toward the left arm, and a level approach folded
# the arm into the table and bumped the corner up without holding it
@pytest.mark.parametrize("seed", [0, 2, 3, 33])
def test_the_experts_lift_is_held(env, seed):
    episode = rollout(env, make_expert(env), seed=seed)
    assert episode.success
    assert env.task.held(env.data) and env.task.lifted(env.data)


def test_one_finger_under_a_raised_corner_is_not_a_hold(env, monkeypatch):
    """With the old level approach (seed 2) the lower finger bumps the corner up while sliding
    under it: lifted, one finger touching, and no success."""
    import kstar_rl.envs.experts.pick_laptop as expert_module
    from kstar_rl.envs.task import touching

    monkeypatch.setattr(expert_module, "APPROACH_RISE", 0.0)
    task, states = env.task, []
    check = task.success

    def spy(model, data):
        fingers = [sum(touching(data, task._laptop, f) for f in hand) for hand in task._fingers]
        states.append((task.lifted(data), max(fingers), check(model, data)))
        return states[-1][2]

    monkeypatch.setattr(task, "success", spy)
    rollout(env, make_expert(env), seed=2)
    bumps = [s for s in states if s[0] and s[1] == 1]
    assert bumps, "the level approach no longer bumps the corner on seed 2"
    assert not any(success for *_, success in bumps)
