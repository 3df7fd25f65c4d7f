"""A task from outside the package, as a user's plugin module: importing it registers
``touch_block`` (recipes: ``imports=[touch_block]``; tests/recipes/test_outside_task.py)."""

from __future__ import annotations

import mujoco

from kstar_rl.envs import TASKS, Task, register_task
from kstar_rl.envs.experts import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.task import add_free_body, finger_masks, geom_mask, set_free_pose, touching
from kstar_rl.geometry import frame_from_axes, quaternion_to_matrix
from kstar_rl.robots import make_robot

BLOCK_HALF = 0.03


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


def register() -> None:
    """Register the task and its expert unless they are there (a test may have removed them)."""
    if "touch_block" not in TASKS:
        register_task(TouchBlock, TouchBlockExpert, replace=True)


register()
