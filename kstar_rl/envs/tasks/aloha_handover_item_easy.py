"""aloha_handover_item_easy — "Handover the item." (ALOHA): one arm grasps a blue block and
lifts it 30 cm while the other arm stays idle (the paper's real-robot task, in simulation).

Real contact grasp. Success: the block's centre is >= 0.30 m above its resting height, it
touches both fingers of the left gripper, and no part of the right arm touches it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import (
    Task,
    add_free_body,
    arm_mask,
    finger_masks,
    geom_mask,
    set_free_pose,
    touching,
)
from kstar_rl.robots import make_robot

BLOCK_HALF = 0.02  # a 4 cm cube
BLOCK_MASS = 0.05
BLOCK_FRICTION = (1.5, 0.01, 0.001)
LIFT = 0.30  # m above the resting height


class AlohaHandoverItemEasy(Task):
    name = "aloha_handover_item_easy"
    instruction = "Handover the item."
    robot = "aloha"
    object_bodies = ("block",)
    # on the left arm's half of the table, within its reach
    origin_low = (-0.22, 0.42)
    origin_high = (-0.08, 0.58)
    yaw_range = np.deg2rad(30.0)

    def build(self, spec, scene):
        add_free_body(
            spec,
            "block",
            mujoco.mjtGeom.mjGEOM_BOX,
            [BLOCK_HALF] * 3,
            BLOCK_MASS,
            [0.1, 0.25, 0.85, 1],
            friction=BLOCK_FRICTION,
        )

    def bind(self, model):
        super().bind(model)
        self._block = geom_mask(model, [model.geom("block").id])
        robot = make_robot(self.robot)
        self._left_fingers = finger_masks(model, robot, "left")
        self._right_arm = arm_mask(model, robot, "right")

    def place(self, model, data, rng):
        set_free_pose(
            model, data, "block", self.frame.to_world([0, 0, BLOCK_HALF]), self.frame.quaternion()
        )

    def success(self, model, data):
        if data.xpos[self._body_ids[0], 2] < self.table_height + BLOCK_HALF + LIFT:
            return False
        held = all(touching(data, self._block, f) for f in self._left_fingers)
        return held and not touching(data, self._block, self._right_arm)
