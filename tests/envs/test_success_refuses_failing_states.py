"""Every task's success check says no to states that are not a success."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from kstar_rl.envs import BimanualEnv
from kstar_rl.envs.task import Task, set_free_pose
from kstar_rl.envs.tasks import TASKS
from kstar_rl.envs.tasks.lift_ball import SUCCESS_HEIGHT_ABOVE_TABLE

# gym-aloha's tasks have gym-aloha's success rule (tests/envs/test_gym_aloha.py)
OWN_TASKS = sorted(name for name, task in TASKS.items() if task.entry_point == Task.entry_point)


@pytest.mark.parametrize("task", OWN_TASKS)
def test_the_start_of_every_episode_is_not_a_success(task):
    env = BimanualEnv(task)
    try:
        for seed in range(3):
            env.reset(seed=seed)
            assert not env.task.success(env.model, env.data), (task, seed)
    finally:
        env.close()


@pytest.mark.parametrize("margin, succeeds", [(-0.005, False), (0.005, True)])
def test_lift_ball_succeeds_only_above_its_height(margin, succeeds):
    env = BimanualEnv("lift_ball")
    try:
        env.reset(seed=0)
        ball = env.task.object_bodies[0]
        position = env.data.xpos[env.model.body(ball).id].copy()
        position[2] = env.task.table_height + SUCCESS_HEIGHT_ABOVE_TABLE + margin
        set_free_pose(env.model, env.data, ball, position, np.array([1.0, 0, 0, 0]))
        mujoco.mj_forward(env.model, env.data)
        assert env.task.success(env.model, env.data) is succeeds
    finally:
        env.close()
