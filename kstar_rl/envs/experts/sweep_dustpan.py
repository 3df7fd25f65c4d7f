"""Expert for sweep_dustpan: the right hand takes the dustpan's grip from above and holds it;
the left hand takes the broom's handle end, pointing down the handle with its fingers closing
across it, pulls the broom off its holder with the head sliding on the table, and sweeps the
head in short strokes along -y, up the ramp and onto the pan.

Closed loop: after the grasp, each stroke is planned from the broom's measured pose and the
hand-in-broom transform measured then, so a broom that turned or slipped in the hand is still
swept flat along the line. Strokes are short because the joint-space motion between keyframes
bows away from a straight line; the head is aimed a few millimetres into the table so that it
stays on it.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.tasks.sweep_dustpan import (
    GRIP_HALF,
    HANDLE_AXIS,
    HEAD_HALF,
    PAN_CENTRE,
    PAN_FLOOR_HALF,
    PAN_WALL,
    RAMP_LENGTH,
    handle_end,
)
from kstar_rl.geometry import frame_from_axes, pose_matrix
from kstar_rl.keys import OBJECT_STATE, TCP_POSE

DOWN = np.array([0.0, 0.0, -1.0])
GRASP_DEPTH = 0.025  # TCP this far down the handle from its end
PULL = 0.06  # first move along -y, clearing the handle from the holder's top
START_Y = 0.135  # head centre behind the dirt region (task y)
STROKE = 0.06


class SweepDustpanExpert(Expert):
    task_name = "sweep_dustpan"
    press = (0.003, 0.006)  # head aimed this far into the table (m)
    start_x = (-0.01, 0.01)  # head centre along the head's axis while sweeping (task x)
    depth = (0.02, 0.03)  # how far past the ramp the head's leading face goes (m)

    def plan(self, rng):
        self._press, self._x, self._depth = (
            rng.uniform(*r) for r in (self.press, self.start_x, self.depth)
        )
        self._hand_in_broom = None
        self._strokes: list[np.ndarray] | None = None
        task = self.env.task
        frame = task.frame
        broom = task.object_state(self.env.data)[0]
        world_broom = pose_matrix(broom[:3], broom[3:])
        axis = world_broom[:3, :3] @ HANDLE_AXIS
        end = world_broom[:3, :3] @ handle_end() + world_broom[:3, 3]
        grasp = end - GRASP_DEPTH * axis
        left_rot = frame_from_axes(-axis, world_broom[:3, :3] @ [1.0, 0.0, 0.0])
        grip = frame.to_world(
            [PAN_CENTRE[0], PAN_CENTRE[1] - PAN_FLOOR_HALF[1] - 2 * PAN_WALL - GRIP_HALF[1], 0]
        )
        grip[2] += 2 * GRIP_HALF[2] - GRASP_DEPTH
        right_rot = frame_from_axes(DOWN, frame.direction([1.0, 0.0, 0.0]))
        self._right = (grip, right_rot)
        return [
            keyframe(
                [(grasp + 0.10 * axis, left_rot, OPEN), (grip + [0, 0, 0.10], right_rot, OPEN)]
            ),
            keyframe([(grasp, left_rot, OPEN), (grip, right_rot, OPEN)]),
            keyframe([(grasp, left_rot, CLOSED), (grip, right_rot, CLOSED)]),
        ]

    def act(self, observation):
        if self._plan:
            return super().act(observation)
        if self._strokes is None:
            self._strokes = self._head_path()
            broom = observation[OBJECT_STATE][0]
            hand = observation[TCP_POSE][0]
            self._hand_in_broom = np.linalg.inv(pose_matrix(broom[:3], broom[3:])) @ pose_matrix(
                hand[:3], hand[3:]
            )
        if not self._strokes:
            return None
        head = self._strokes.pop(0)
        frame = self.env.task.frame
        world_broom = np.eye(4)
        world_broom[:3, :3] = frame.rotation
        world_broom[:3, 3] = frame.to_world(head)
        hand = world_broom @ self._hand_in_broom
        grip, right_rot = self._right
        return keyframe([(hand[:3, 3], hand[:3, :3], CLOSED), (grip, right_rot, CLOSED)])

    def _head_path(self) -> list[np.ndarray]:
        """Head centres (task frame) of the strokes: pull off, slide behind the dirt, sweep."""
        task = self.env.task
        broom = task.object_state(self.env.data)[0]
        rest = task.frame.rotation.T @ (broom[:3] - task.frame.position)
        on_table = HEAD_HALF[2] - self._press
        path = [np.array([rest[0], rest[1] - PULL, on_table])]
        for x in np.linspace(rest[0], self._x, 4)[1:]:
            path.append(np.array([x, START_Y, on_table]))
        mouth = PAN_CENTRE[1] + PAN_FLOOR_HALF[1] + RAMP_LENGTH  # ramp's front edge (task y)
        before_ramp = mouth + HEAD_HALF[1] + 0.005
        n = int(np.ceil((START_Y - before_ramp) / STROKE))
        for y in np.linspace(START_Y, before_ramp, n + 1)[1:]:
            path.append(np.array([self._x, y, on_table]))
        floor = on_table + 2 * PAN_FLOOR_HALF[2]
        last = PAN_CENTRE[1] + PAN_FLOOR_HALF[1] - self._depth - HEAD_HALF[1]
        path.append(np.array([self._x, mouth - RAMP_LENGTH / 2, on_table + PAN_FLOOR_HALF[2]]))
        path.append(np.array([self._x, last, floor]))
        return path
