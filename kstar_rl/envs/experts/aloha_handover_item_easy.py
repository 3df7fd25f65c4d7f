"""Expert for aloha_handover_item_easy: the left gripper comes down over the block with its
jaws across the block's faces, closes, and lifts it 36–40 cm; the right arm holds its pose."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.task import yaw_of
from kstar_rl.geometry import frame_from_axes, quaternion_to_matrix

DOWN = np.array([0.0, 0.0, -1.0])


class AlohaHandoverItemExpert(Expert):
    task_name = "aloha_handover_item_easy"
    grasp_height = (0.008, 0.014)  # TCP above the block centre: the pads clear the table (m)
    lift = (0.36, 0.40)  # TCP rise (m); the block sags a little in the jaws
    draw_in = 0.08  # horizontal move toward the left base while rising (m)

    def plan(self, rng):
        env = self.env
        block = env.task.object_state(env.data)[0]
        centre, yaw = block[:3], yaw_of(block[3:])
        yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4  # a cube: any face pair will do
        fingers = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        grasp_rot = frame_from_axes(DOWN, fingers, *env.robot.tcp_axes)
        grasp = centre + [0, 0, rng.uniform(*self.grasp_height)]
        above = grasp + [0, 0, 0.10]
        # rise while drawing in toward the arm's base: a vertical gripper reaches higher there
        base = np.asarray(env.robot.arms["left"].base_pose.position)
        inward = (base - grasp) * [1, 1, 0]
        inward *= self.draw_in / np.linalg.norm(inward)
        lifted = grasp + inward + [0, 0, rng.uniform(*self.lift)]
        right = env.tcp_poses()[1]
        idle = (right[:3], quaternion_to_matrix(right[3:]), OPEN)
        left = [
            (above, grasp_rot, OPEN),
            (grasp, grasp_rot, OPEN),
            (grasp, grasp_rot, CLOSED),
            (lifted, grasp_rot, CLOSED),
        ]
        return [keyframe([pose, idle]) for pose in left]
