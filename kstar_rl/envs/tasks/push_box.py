"""push_box — "Push the box to the red area.": both arms push a 50 kg box 0.37 m along +y.

One arm cannot move it: the box-table friction (an explicit contact pair) needs more force than
one Panda's servos deliver. Success: the box's footprint overlaps the 10 x 10 cm patch at the
centre of the red target area.
"""

from __future__ import annotations

import mujoco
import numpy as np

from kstar_rl.envs.scene import TABLE_GEOM
from kstar_rl.envs.task import (
    Task,
    add_free_body,
    add_marker,
    rectangles_overlap,
    set_free_pose,
    set_mocap_pose,
    yaw_of,
)

BOX_HALF = np.array([0.192, 0.096, 0.064])  # 0.384 x 0.192 x 0.128
BOX_MASS = 50.0
BOX_START = np.array([-0.01, -0.22])  # task frame
BOX_TABLE_FRICTION = 0.45  # both arms push it reliably; one alone mostly only turns it
TARGET_CENTRE = np.array([0.01, 0.30])  # task frame
TARGET_AREA_HALF = np.array([0.10, 0.165])  # 0.20 x 0.33 red area
SUCCESS_PATCH_HALF = np.array([0.05, 0.05])  # 0.10 x 0.10 patch at its centre


class PushBox(Task):
    name = "push_box"
    instruction = "Push the box to the red area."
    object_bodies = ("box",)
    # The box starts near the middle (y ~ -0.05) so the left arm (base at y = +0.3) reaches
    # behind it without crossing the right arm, and ends within the right arm's reach. x from
    # 0.0, not -0.04: nearer the bases, the left hand's approach pose behind the box's -x end
    # met the right arm's shoulder (links 0-2) on 4 of seeds 20-39 (docs/tasks.md).
    origin_low = (0.0, 0.0925)
    origin_high = (0.08, 0.1525)
    yaw_range = np.deg2rad(10.0)

    def build(self, spec, scene):
        add_free_body(
            spec,
            "box",
            mujoco.mjtGeom.mjGEOM_BOX,
            BOX_HALF,
            BOX_MASS,
            [0.55, 0.4, 0.25, 1],
            condim=3,
        )
        spec.add_pair(
            geomname1="box",
            geomname2=TABLE_GEOM,
            condim=3,
            friction=[BOX_TABLE_FRICTION, BOX_TABLE_FRICTION, 0.005, 0.0001, 0.0001],
        )
        add_marker(spec, "target_area", [*TARGET_AREA_HALF, 0.0005], [0.85, 0.1, 0.1, 1])

    def place(self, model, data, rng):
        f = self.frame
        set_free_pose(model, data, "box", f.to_world([*BOX_START, BOX_HALF[2]]), f.quaternion())
        set_mocap_pose(
            model, data, "target_area", f.to_world([*TARGET_CENTRE, 0.0006]), f.quaternion()
        )
        # the success patch's centre, fixed for the episode (the check runs every control step)
        self._patch = f.to_world([*TARGET_CENTRE, 0.0])

    def success(self, model, data):
        box = self._body_ids[0]
        patch = self._patch
        resting = data.xpos[box, 2] < self.table_height + 2 * BOX_HALF[2]
        return resting and rectangles_overlap(
            data.xpos[box],
            BOX_HALF[:2],
            yaw_of(data.xquat[box]),
            patch,
            SUCCESS_PATCH_HALF,
            self.frame.yaw,
        )
