"""sweep_dustpan's own rules: dirt counted in the pan's frame, and the optional grasp assist."""

import mujoco
import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv, make_torchrl_env
from kstar_rl.envs.experts import make_expert
from kstar_rl.envs.experts.base import expert_rng
from kstar_rl.envs.task import set_free_pose
from kstar_rl.envs.tasks import make_task
from kstar_rl.envs.tasks.sweep_dustpan import (
    DIRT_COUNT,
    DIRT_HALF,
    PAN_FLOOR_HALF,
    SweepDustpan,
)


def put_dirt_on_pan(env, offsets):
    """Dirt cubes resting on the pan's floor at ``offsets`` [5, 2] from its centre (pan frame)."""
    model, data = env.model, env.data
    pan = model.body("dustpan").id
    rot = data.xmat[pan].reshape(3, 3)
    for i, (dx, dy) in enumerate(offsets):
        local = np.array([dx, dy, PAN_FLOOR_HALF[2] + DIRT_HALF])
        set_free_pose(model, data, f"dirt_{i}", data.xpos[pan] + rot @ local, data.xquat[pan])
    mujoco.mj_forward(model, data)


@pytest.fixture(scope="module")
def env():
    env = BimanualEnv("sweep_dustpan")
    yield env
    env.close()


def test_dirt_counts_only_inside_the_volume_on_the_pan(env):
    env.reset(seed=0)
    task = env.task
    assert not task.dirt_in_pan(env.data).any()  # the dirt starts in front of the pan
    inside = np.linspace([-0.1, -0.06], [0.1, 0.06], DIRT_COUNT)
    put_dirt_on_pan(env, inside)
    assert task.dirt_in_pan(env.data).all() and task.success(env.model, env.data)
    outside = inside.copy()
    outside[2, 1] = 0.085  # past the mouth (the volume is 0.15 deep)
    put_dirt_on_pan(env, outside)
    assert task.dirt_in_pan(env.data).tolist() == [True, True, False, True, True]
    assert not task.success(env.model, env.data)


def test_volume_moves_with_the_pan(env):
    env.reset(seed=0)
    model, data = env.model, env.data
    pan = model.body("dustpan").id
    turned = np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)])  # 23 degrees about z
    set_free_pose(model, data, "dustpan", data.xpos[pan] + [0.03, -0.02, 0.0], turned)
    mujoco.mj_forward(model, data)
    put_dirt_on_pan(env, np.linspace([-0.11, -0.065], [0.11, 0.065], DIRT_COUNT))
    assert env.task.success(model, data)


def test_grasp_assist_welds_on_close_and_releases_on_open():
    env = BimanualEnv(SweepDustpan(grasp_assist=True))
    weld = env.model.equality("broom_grasp").id
    expert = make_expert(env)
    obs, _ = env.reset(seed=0)
    expert.reset(expert_rng(0))
    for _ in range(2):  # above the handle, then around it: open, nothing welded
        obs, *_ = env.step(expert.act(obs))
        assert not env.data.eq_active[weld]
    close = expert.act(obs)
    obs, *_ = env.step(close)
    assert env.data.eq_active[weld]
    # welded where it was held: the broom follows the hand 5 cm up without slipping
    broom_before = obs["object_state"][0, :3].copy()
    lift = close.copy()
    lift[2] += 0.05
    obs, *_ = env.step(lift)
    np.testing.assert_allclose(obs["object_state"][0, :3] - broom_before, [0, 0, 0.05], atol=0.01)
    release = lift.copy()
    release[7] = 1.0
    env.step(release)
    assert not env.data.eq_active[weld]
    env.close()


def test_contact_only_by_default(env):
    assert not env.task.grasp_assist
    assert "broom_grasp" not in [env.model.equality(i).name for i in range(env.model.neq)]


def test_bad_head_friction_is_refused():
    with pytest.raises(ValueError, match="head_friction"):
        SweepDustpan(head_friction=0.0)


def test_task_options_reach_the_task_by_name():
    """The grasp assist switched on through the env's name-based construction, as the
    evaluation recipe does (``+task_options.grasp_assist=true``); unknown options are named."""
    env = make_torchrl_env("sweep_dustpan", task_options={"grasp_assist": True})
    task = env.base_env._env.unwrapped.task
    assert task.grasp_assist
    env.close()
    with pytest.raises(ValueError, match=r"no option 'grasp'.*grasp_assist"):
        make_task("sweep_dustpan", grasp=True)
    with pytest.raises(ValueError, match="not to a Task instance"):
        BimanualEnv(SweepDustpan(), task_options={"grasp_assist": True})
