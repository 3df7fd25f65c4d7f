"""A task defined outside the package, registered with `register_task`, runs through
collection -> training -> evaluation at tiny scale, with no edit inside kstar_rl."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs import TASKS, BimanualEnv, Task, env_id, register_task
from kstar_rl.envs.experts import CLOSED, EXPERTS, OPEN, Expert, keyframe, make_expert, rollout
from kstar_rl.envs.task import add_free_body, finger_masks, geom_mask, set_free_pose, touching
from kstar_rl.evaluation import evaluate
from kstar_rl.geometry import frame_from_axes, quaternion_to_matrix
from kstar_rl.robots import make_robot
from kstar_rl.training import TrainSettings, load_policy, train

BLOCK_HALF = 0.03
TINY = {"denoiser_hidden": 32, "state_hidden": 32, "fusion_hidden": 32, "graph_hidden": 8,
        "joint_head_hidden": 32}  # fmt: skip


class TouchBlock(Task):
    name = "touch_block"
    instruction = "Touch the block."
    object_bodies = ("block",)
    origin_low, origin_high = (0.10, -0.15), (0.20, -0.05)

    def build(self, spec, scene):
        add_free_body(
            spec, "block", mujoco.mjtGeom.mjGEOM_BOX, [BLOCK_HALF] * 3, 0.2, [0.2, 0.6, 0.2, 1]
        )

    def bind(self, model):
        super().bind(model)
        self._block = geom_mask(model, [model.geom("block").id])
        self._right_fingers = finger_masks(model, make_robot(self.robot), "right")

    def place(self, model, data, rng):
        centre = self.frame.to_world([0.0, 0.0, BLOCK_HALF])
        set_free_pose(model, data, "block", centre, self.frame.quaternion())

    def success(self, model, data):
        return any(touching(data, self._block, finger) for finger in self._right_fingers)


class TouchBlockExpert(Expert):
    task_name = "touch_block"

    def plan(self, rng):
        top = self.env.task.frame.to_world([0.0, 0.0, 2 * BLOCK_HALF])
        home = self.env.tcp_poses()[0]
        left = (home[:3], quaternion_to_matrix(home[3:]), OPEN)
        down = frame_from_axes([0.0, 0.0, -1.0], [1.0, 0.0, 0.0])
        above = top + [0.0, 0.0, rng.uniform(0.08, 0.12)]
        return [keyframe([left, (above, down, CLOSED)]), keyframe([left, (top, down, CLOSED)])]


@pytest.fixture(scope="module")
def registered():
    register_task(TouchBlock, TouchBlockExpert)
    yield
    TASKS.pop("touch_block")  # other tests see the built-in registries only
    EXPERTS.pop("touch_block")


def test_register_task_refuses_what_it_cannot_run(registered):
    with pytest.raises(TypeError, match="Task subclass"):
        register_task(object)
    with pytest.raises(ValueError, match="taken by TouchBlock"):
        register_task(type("Other", (TouchBlock,), {}))

    class Elsewhere(TouchBlock):
        name = "touch_block_elsewhere"
        robot = "ur5"

    with pytest.raises(ValueError, match=r"'ur5'.*register_scene"):
        register_task(Elsewhere)


def test_an_outside_task_collects_trains_and_evaluates(registered, tmp_path):
    assert env_id("touch_block") == "kstar_rl/TouchBlock-v0"
    env = BimanualEnv("touch_block")
    episodes = [rollout(env, make_expert(env), seed) for seed in range(3)]
    env.close()
    assert all(e.success for e in episodes)

    store = str(tmp_path / "touch_block.zarr")
    collect(store, CollectionConfig("touch_block", 2))
    assert ZarrStorage(store).n_episodes == 2
    result = train(
        TrainSettings(
            store=store, out_dir=str(tmp_path / "run"), steps=3, batch_size=8, warmup_steps=1,
            log_every=1, checkpoint_every=3, progress=False, model=dict(TINY),
        )
    )  # fmt: skip
    report = evaluate(load_policy(result["checkpoint"]), "touch_block", episodes=2)
    summary = report.summary()
    assert summary["episodes"] == 2 and summary["errors"] == 0
    assert np.isfinite(result["losses"][-1][1])
