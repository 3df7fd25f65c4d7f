"""Expert for push_box: both hands, pointing down with closed fingers side by side across the
push, lowered behind the box's -y face near each x end, push it along +y in short strokes, then
lift away.

Closed loop: every stroke is planned from the box's current pose; both hands end a stroke on one
line across the push direction, so a box that turned during one stroke is squared up by the
next. The fingers lie across the push so that the two fingers' mirror-image side faces touch
the box (with the fingers along the push, one finger's slanted back face shoves it sideways).

The box starts in front of the right arm, so the left hand works under the right arm at the
start. The transit from home takes three keyframes so that the arms do not touch there
(info["self_collision"]): the right hand first swings out (against the push) and up, which puts
its elbow on the outer side; then the left hand alone goes to its approach pose; then the right
hand to its own. Moving both at once, the left wrist crossed the right forearm's path in every
episode; the right hand going to its approach pose first puts its forearm over the left's.
At the end of the push the right arm reaches across to the left's side; its hand pushes nearer
its corner of the face so that its forearm passes farther from the left's. Arm-arm contact is
left in under 10% of episodes (docs/tasks.md), and collection refuses those.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, Expert, keyframe
from kstar_rl.envs.task import TaskFrame, yaw_of
from kstar_rl.envs.tasks.push_box import BOX_HALF, SUCCESS_PATCH_HALF, TARGET_CENTRE
from kstar_rl.geometry import frame_from_axes
from kstar_rl.keys import OBJECT_STATE, TCP_POSE

FINGER_HALF_THICKNESS = 0.012  # closed fingers' side face from the TCP along the push
CLEARANCE = 0.05  # hands start this far behind the face
MAX_STROKES = 8
MIN_STROKE = 0.04  # a shorter stroke barely loads the servos and the 50 kg box stays put
# above the table, before lowering behind the box. The left hand's approach pose lies under
# the right forearm: at 0.25 the two arms' IK configurations interpenetrate on 13 of 20 seeds
# and 60% of first keyframes end more than 3 cm off (the arms jam), which a policy's millimetre
# errors turn into a lottery; at 0.15 (2 cm above the box top) 2/20 and 3%.
APPROACH_HEIGHT = 0.15
# the right hand's first transit keyframe: this far from its approach pose against the push
# and up (m); it turns the right elbow outward before the left hand comes under the arm
RIGHT_SWING_OUT = (0.20, 0.10)


class PushBoxExpert(Expert):
    task_name = "push_box"
    ends = (0.12, 0.15)  # hands' distance from the box centre along its x axis (m)
    # the right hand (+x end) this much nearer its corner: at the end of the push the right arm
    # reaches across to the left's side, and its forearm then passes farther from the left's
    right_end_extra = 0.015
    push_height = (0.05, 0.07)  # TCP height above the table while pushing (m)
    overshoot = (0.025, 0.045)  # box centre goes this far past the patch's near edge (m)
    stroke = (0.10, 0.14)  # box travel per keyframe (m)
    lead = 0.03  # hands aim this far beyond the face, so the servos press on it
    # The left hand takes the -x end (nearer the bases): with the +x end its forearm crosses over
    # the right hand for the whole push, and the arms touch in every episode.
    left_end = -1

    def plan(self, rng):
        self._rng = rng
        self._ends, self._height, overshoot = (
            rng.uniform(*r) for r in (self.ends, self.push_height, self.overshoot)
        )
        self._goal = TARGET_CENTRE[1] - SUCCESS_PATCH_HALF[1] - BOX_HALF[1] + overshoot
        self._phase, self._strokes = "swing_out", 0
        return []

    def act(self, observation):
        task = self.env.task
        table = task.table_height
        box = observation[OBJECT_STATE][0]
        box_frame = TaskFrame(np.asarray(box[:3], float), yaw_of(box[3:]))
        push = task.frame.direction([0, 1, 0])
        # the two contact points on the -y face, and how far along the push each one is
        behind = -(BOX_HALF[1] + FINGER_HALF_THICKNESS)
        contacts = [
            box_frame.to_world([s * (self._ends + extra), behind, 0.0])
            for s, extra in zip(self._signs, (0.0, self.right_end_extra), strict=True)
        ]
        along = [(c - task.frame.position) @ push for c in contacts]
        progress = (box_frame.position - task.frame.position) @ push
        if self._phase in ("swing_out", "left_in", "right_in"):
            approach = self._hands(contacts, [-CLEARANCE, -CLEARANCE], table + APPROACH_HEIGHT)
            return self._transit(approach, observation[TCP_POSE])
        if self._phase == "lower":
            self._phase = "push"
            return self._hands(contacts, [-CLEARANCE, -CLEARANCE], table + self._height)
        if self._phase == "push":
            remaining = self._goal - progress
            if remaining > 0.005 and self._strokes < MAX_STROKES:
                self._strokes += 1
                # both hands end the stroke on one line across the push: a turned box squares up
                step = min(max(remaining, MIN_STROKE), self._rng.uniform(*self.stroke))
                line = max(along) + step
                return self._hands(
                    contacts, [line - a + self.lead for a in along], table + self._height
                )
            self._phase = "retract"
            return self._hands(contacts, [-CLEARANCE, -CLEARANCE], table + APPROACH_HEIGHT)
        return None

    def _transit(self, approach: np.ndarray, tcp_pose: np.ndarray) -> np.ndarray:
        """The next of the three transit keyframes from home to the approach poses: right
        hand out, left hand in, right hand in. A hand that waits holds its present pose."""
        hands = approach.reshape(2, 8).copy()
        if self._phase == "swing_out":
            back, up = RIGHT_SWING_OUT
            hands[1, :3] += -back * self.env.task.frame.direction([0, 1, 0]) + [0.0, 0.0, up]
            waiting, self._phase = 0, "left_in"
        elif self._phase == "left_in":
            waiting, self._phase = 1, "right_in"
        else:
            waiting, self._phase = None, "lower"
        if waiting is not None:
            hands[waiting, :7] = tcp_pose[waiting]
        return hands.reshape(-1).astype(np.float32)

    @property
    def _signs(self):
        return (self.left_end, -self.left_end)

    def _hands(self, contacts, advances, z: float) -> np.ndarray:
        push = self.env.task.frame.direction([0, 1, 0])
        across = self.env.task.frame.direction([1, 0, 0])
        # fingers side by side across the push: mirror-image contacts, no sideways shove
        rotation = frame_from_axes([0.0, 0.0, -1.0], across)
        hands = []
        for contact, advance in zip(contacts, advances, strict=True):
            point = contact + advance * push
            point[2] = z
            hands.append((point, rotation, CLOSED))
        return keyframe(hands)
