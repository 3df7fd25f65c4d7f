"""handover_item_easy — "Handover the item.": the left hand picks a small red cuboid and passes
it to the right hand.

Real contact grasps (no attachment). Success (RLBench2's condition): the item touches both
fingers of the right hand, touches no finger of the left hand, and its centre is at world
z >= 0.80.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.task import (
    Task,
    add_free_body,
    finger_masks,
    geom_mask,
    set_free_pose,
    touching,
)
from kstar_rl.robots import make_robot

ITEM_HALF = np.array([0.02, 0.02, 0.04])  # 0.04 x 0.04 x 0.08
ITEM_MASS = 0.128
ITEM_FRICTION = (1.5, 0.01, 0.001)
REGION_HALF = np.array([0.23, 0.155])  # 0.46 x 0.31 region the item stands in
REGION_MARGIN = 0.05  # keep the item this far inside the region's edges
SUCCESS_HEIGHT = 0.80  # world z of the item centre


class HandoverItemEasy(Task):
    name = "handover_item_easy"
    instruction = "Handover the item."
    object_bodies = ("item",)
    origin_low = (0.12, 0.02)
    origin_high = (0.22, 0.12)
    yaw_range = np.deg2rad(22.5)

    def build(self, spec, scene):
        add_free_body(
            spec,
            "item",
            mujoco.mjtGeom.mjGEOM_BOX,
            ITEM_HALF,
            ITEM_MASS,
            [0.85, 0.1, 0.1, 1],
            friction=ITEM_FRICTION,
        )

    def bind(self, model):
        super().bind(model)
        self._item = geom_mask(model, [model.geom("item").id])
        robot = make_robot(self.robot)
        self._fingers = {arm: finger_masks(model, robot, arm) for arm in robot.arm_names}

    def place(self, model, data, rng):
        local = rng.uniform(-(REGION_HALF - REGION_MARGIN), REGION_HALF - REGION_MARGIN)
        position = self.frame.to_world([*local, ITEM_HALF[2]])
        set_free_pose(model, data, "item", position, self.frame.quaternion(rng.uniform(-0.3, 0.3)))

    def held_by(self, model, data, arm: str) -> bool:
        """Both fingers of ``arm`` touch the item."""
        return all(touching(data, self._item, f) for f in self._fingers[arm])

    def success(self, model, data):
        if data.xpos[self._body_ids[0], 2] < SUCCESS_HEIGHT:  # cheap test first
            return False
        left_touches = any(touching(data, self._item, f) for f in self._fingers["left"])
        return not left_touches and self.held_by(model, data, "right")
