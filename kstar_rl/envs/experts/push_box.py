"""Expert for push_box: both hands, pointing down with closed fingers, lowered behind the box's
-y face at each x end, push it along +y in short strokes, then lift away.

Closed loop: every stroke is planned from the box's current pose (its face and yaw), so a box
that turned a little during one stroke is squared up by the next.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, Expert, keyframe
from kstar_rl.envs.task import TaskFrame, yaw_of
from kstar_rl.envs.tasks.push_box import BOX_HALF, SUCCESS_PATCH_HALF, TARGET_CENTRE
from kstar_rl.geometry import frame_from_axes

FINGER_HALF_THICKNESS = 0.012  # closed fingers' outer face from the TCP along the push
CLEARANCE = 0.05  # hands start this far behind the face
MAX_STROKES = 8


class PushBoxExpert(Expert):
    task_name = "push_box"
    ends = (0.12, 0.15)  # hands' distance from the box centre along its x axis (m)
    push_height = (0.05, 0.07)  # TCP height above the table while pushing (m)
    overshoot = (0.04, 0.07)  # box centre goes this far past the patch's near edge (m)
    stroke = (0.10, 0.14)  # box travel per keyframe (m)
    lead = 0.03  # hands aim this far beyond the face, so the servos press on it
    left_end = -1  # which end of the box (-x or +x) the left hand takes

    def plan(self, rng):
        self._rng = rng
        self._ends, self._height, overshoot = (
            rng.uniform(*r) for r in (self.ends, self.push_height, self.overshoot)
        )
        self._goal = TARGET_CENTRE[1] - SUCCESS_PATCH_HALF[1] - BOX_HALF[1] + overshoot
        self._phase, self._strokes = "above", 0
        return []

    def act(self, observation):
        task = self.env.task
        table = task.table_height
        box = observation["object_state"][0]
        box_frame = TaskFrame(np.asarray(box[:3], float), yaw_of(box[3:]))
        progress = (box_frame.position - task.frame.position) @ task.frame.direction([0, 1, 0])
        behind = -(BOX_HALF[1] + FINGER_HALF_THICKNESS)
        if self._phase == "above":
            self._phase = "lower"
            return self._hands(box_frame, behind - CLEARANCE, table + 0.25)
        if self._phase == "lower":
            self._phase = "push"
            return self._hands(box_frame, behind - CLEARANCE, table + self._height)
        if self._phase == "push":
            remaining = self._goal - progress
            if remaining > 0.005 and self._strokes < MAX_STROKES:
                self._strokes += 1
                step = min(remaining, self._rng.uniform(*self.stroke))
                return self._hands(box_frame, behind + step + self.lead, table + self._height)
            self._phase = "retract"
            return self._hands(box_frame, behind - CLEARANCE, table + 0.25)
        return None

    def _hands(self, box: TaskFrame, y: float, z: float) -> np.ndarray:
        down = np.array([0.0, 0.0, -1.0])
        rotation = frame_from_axes(down, box.direction([0, 1, 0]))
        hands = []
        for sign in (self.left_end, -self.left_end):
            point = box.to_world([sign * self._ends, y, 0.0])
            point[2] = z
            hands.append((point, rotation, CLOSED))
        return keyframe(hands)
