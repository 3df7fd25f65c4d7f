"""Expert for pick_laptop: the right hand (closed, pointing down) pushes the laptop along +y
by its -y side face until its +y edge overhangs the holder; the left hand, pointing forward
(task +x) with its jaws opening vertically, slides its lower finger under the overhanging
front corner, closes on it and lifts that corner: the laptop tilts up off the holder.

Closed loop: each push stroke is planned from the laptop's and the holder's current poses,
until the edge overhangs enough (the laptop can lag behind the hand); the grasp is planned from
the laptop's pose after the push.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.task import TaskFrame, yaw_of
from kstar_rl.envs.tasks.pick_laptop import BASE_HALF, HOLDER_HALF, LID_HALF
from kstar_rl.geometry import frame_from_axes
from kstar_rl.keys import OBJECT_STATE

DOWN = np.array([0.0, 0.0, -1.0])
UP = np.array([0.0, 0.0, 1.0])
FINGER_HALF_THICKNESS = 0.012  # closed fingers' face from the TCP along the push
THICKNESS = 2 * BASE_HALF[2] + 2 * LID_HALF[2]
# With its jaws opening vertically the hand reaches ~0.108 m below the TCP: centred on the
# laptop (0.108 m above the table) it would touch the table. The TCP goes this much higher;
# the lower finger then meets the laptop first and lifts the corner as the jaws close.
GRASP_RAISE = 0.012
MAX_STROKES = 3
# The left hand starts its horizontal approach this far above the grasp height and descends
# onto it while sliding in. Level with it, the hand folds the arm into the table and shoves the
# laptop when the push has turned it a few degrees toward the left arm: 11 of seeds 0-99 failed
# that way, 1 with the rise.
APPROACH_RISE = 0.04
LEAD = 0.01  # the hand aims this far past where the face should end, so the servo presses


class PickLaptopExpert(Expert):
    task_name = "pick_laptop"
    overhang = (0.095, 0.105)  # the +y edge ends this far past the holder's side (m)
    push_height = (0.004, 0.008)  # right TCP above the laptop's bottom face (m)
    grasp_side = (0.028, 0.034)  # left TCP inside the laptop's +y edge (m)
    grasp_depth = (0.025, 0.035)  # left TCP behind the laptop's front edge (m)
    lift = (0.08, 0.10)

    def plan(self, rng):
        self._rng = rng
        self._phase, self._strokes = "above", 0
        self._target = rng.uniform(*self.overhang)
        self._height = rng.uniform(*self.push_height)
        self._left_rest = self.env.tcp_poses()[0, :3]
        return []

    def act(self, observation):
        if self._phase == "grasp":
            return super().act(observation)
        laptop, holder = observation[OBJECT_STATE][0], observation[OBJECT_STATE][2]
        frame = self.env.task.frame
        side = frame.direction([0, 1, 0])
        overhang = (laptop[:3] - holder[:3]) @ side + BASE_HALF[1] - HOLDER_HALF[1]
        # the hand's face on the laptop's -y side face, at the pushing height
        face = np.asarray(laptop[:3], float) - (BASE_HALF[1] + FINGER_HALF_THICKNESS) * side
        face[2] = laptop[2] - BASE_HALF[2] + self._height + 0.01
        if self._phase == "above":
            self._phase = "lower"
            return self._push(face - 0.04 * side + 0.12 * UP)
        if self._phase == "lower":
            self._phase = "push"
            return self._push(face - 0.04 * side)
        if self._phase == "push" and overhang < self._target - 0.01 and self._strokes < MAX_STROKES:
            self._strokes += 1  # closed loop: the laptop may lag behind the hand
            return self._push(face + (self._target - overhang + LEAD) * side)
        if self._phase == "push":
            self._phase = "retract"
            return self._push(face + 0.12 * UP)
        self._phase = "grasp"
        self._plan = self._grasp(observation)
        return super().act(observation)

    def _push(self, point: np.ndarray) -> np.ndarray:
        push_rot = frame_from_axes(DOWN, self.env.task.frame.direction([1, 0, 0]))
        left_rot = self._left_rotation(self.env.task.frame.yaw)
        return keyframe([(self._left_rest, left_rot, OPEN), (point, push_rot, CLOSED)])

    @staticmethod
    def _left_rotation(yaw: float) -> np.ndarray:
        approach = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # task +x: under the front edge
        return frame_from_axes(approach, UP)

    def _grasp(self, observation) -> list[np.ndarray]:
        rng = self._rng
        laptop = observation[OBJECT_STATE][0]
        frame = TaskFrame(np.asarray(laptop[:3], float), yaw_of(laptop[3:]))
        corner = [
            -BASE_HALF[0] + rng.uniform(*self.grasp_depth),
            BASE_HALF[1] - rng.uniform(*self.grasp_side),
            0.0,
        ]
        edge = frame.to_world(corner)
        edge[2] = laptop[2] - BASE_HALF[2] + THICKNESS / 2 + GRASP_RAISE
        forward = frame.direction([1, 0, 0])
        rot = self._left_rotation(frame.yaw)
        lift = rng.uniform(*self.lift)
        right_rest = self.env.tcp_poses()[1]
        right = (right_rest[:3], self._last_right_rotation(), CLOSED)
        left = [
            (edge - 0.07 * forward + APPROACH_RISE * UP, rot, OPEN),
            (edge, rot, OPEN),
            (edge, rot, CLOSED),
            (edge + lift * UP, rot, CLOSED),
        ]
        return [keyframe([a, right]) for a in left]

    def _last_right_rotation(self) -> np.ndarray:
        return frame_from_axes(DOWN, self.env.task.frame.direction([1, 0, 0]))
