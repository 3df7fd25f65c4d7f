"""Expert for handover_item_easy: the left hand grasps the item from above and lifts it to a
handover point with its faces squared to the world axes; the right hand, approaching
horizontally from -y, grasps the item's lower half; the left hand opens and withdraws."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.task import yaw_of
from kstar_rl.geometry import frame_from_axes

DOWN = np.array([0.0, 0.0, -1.0])


def _fold(yaw: float) -> float:
    """The item is square in plan: any multiple of 90 degrees grasps it the same way."""
    return (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4


class HandoverItemExpert(Expert):
    task_name = "handover_item_easy"
    grasp_height = (0.005, 0.015)  # left TCP above the item centre (m)
    handover = ((0.18, 0.26), (-0.04, 0.04), (1.02, 1.08))  # handover point (world, m)
    lower_grip = (0.03, 0.04)  # right TCP below the left TCP (m)
    depth = (-0.015, -0.005)  # right TCP short of (-) the item's axis along +y (m)

    def plan(self, rng):
        env = self.env
        item = env.task.object_state(env.data)[0]
        centre, yaw = item[:3], _fold(yaw_of(item[3:]))
        fingers = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # across the item's width
        grasp_rot = frame_from_axes(DOWN, fingers)
        square_rot = frame_from_axes(DOWN, [1.0, 0.0, 0.0])
        right_rot = frame_from_axes([0.0, 1.0, 0.0], [1.0, 0.0, 0.0])  # pointing +y
        grasp = centre + [0, 0, rng.uniform(*self.grasp_height)]
        above = grasp + [0, 0, 0.12]
        point = np.array([rng.uniform(*r) for r in self.handover])
        low = point - [0, 0, rng.uniform(*self.lower_grip)] + [0, rng.uniform(*self.depth), 0]
        right_home = env.tcp_poses()[1, :3]
        right_wait = low + [0, -0.18, 0]
        right_pre = low + [0, -0.08, 0]
        retreat = point + [0, 0.10, 0.10]
        left = [
            (above, grasp_rot, OPEN),
            (grasp, grasp_rot, OPEN),
            (grasp, grasp_rot, CLOSED),
            (point, square_rot, CLOSED),
            (point, square_rot, CLOSED),
            (point, square_rot, CLOSED),
            (point, square_rot, OPEN),
            (retreat, square_rot, OPEN),
        ]
        right = [
            (right_home, right_rot, OPEN),
            (right_home, right_rot, OPEN),
            (right_home, right_rot, OPEN),
            (right_wait, right_rot, OPEN),
            (right_pre, right_rot, OPEN),
            (low, right_rot, CLOSED),
            (low, right_rot, CLOSED),
            (low, right_rot, CLOSED),
        ]
        return [keyframe([a, b]) for a, b in zip(left, right, strict=True)]
