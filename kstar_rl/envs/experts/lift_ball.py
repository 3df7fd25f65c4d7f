"""Expert for lift_ball: open hands (four fingertips) press the ball from -y and +y, then rise.

The open fingers lie along the task frame x axis, so each hand touches the ball at two points
and the ball cannot roll out forward or backward between the two hands.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import OPEN, Expert, keyframe
from kstar_rl.envs.tasks.lift_ball import BALL_RADIUS
from kstar_rl.geometry import frame_from_axes


class LiftBallExpert(Expert):
    task_name = "lift_ball"
    squeeze = (0.015, 0.025)  # how far inside the surface each hand aims (m)
    height = (-0.045, -0.035)  # contact height below the equator (m): the hands cradle it
    gap = (0.06, 0.10)  # pre-contact clearance (m)
    lift = (0.22, 0.28)  # rise (m)

    def plan(self, rng):
        frame = self.env.task.frame
        centre = self.env.task.object_state(self.env.data)[0, :3]
        squeeze, dz, gap, lift = (
            rng.uniform(*r) for r in (self.squeeze, self.height, self.gap, self.lift)
        )
        side = frame.direction([0, 1, 0])  # task +y: the left arm's side
        forward = frame.direction([1, 0, 0])
        poses = []
        for offset, z in (
            (BALL_RADIUS + gap + 0.05, 0.25),  # above and beside: the swing from home clears it
            (BALL_RADIUS + gap, 0.0),
            (BALL_RADIUS - squeeze, 0.0),
            (BALL_RADIUS - squeeze, lift),
        ):
            up = np.array([0.0, 0.0, dz + z])
            left = centre + offset * side + up
            right = centre - offset * side + up
            poses.append(
                keyframe(
                    [
                        (left, frame_from_axes(-side, forward), OPEN),
                        (right, frame_from_axes(side, forward), OPEN),
                    ]
                )
            )
        return poses
