"""Expert for aloha_lift_plate: each gripper comes down over the rim on its side, jaws across
the rim, closes, and both rise together, then hold the plate up."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe
from kstar_rl.envs.task import TaskFrame, yaw_of
from kstar_rl.envs.tasks.aloha_lift_plate import BASE_HALF, RIM_X
from kstar_rl.geometry import frame_from_axes

DOWN = np.array([0.0, 0.0, -1.0])
HOLD_KEYFRAMES = 3  # each keyframe lasts >= 1 s (motion, gripper time, settle): 3 s held
# the ViperX fingertips reach this far below its TCP when pointing down (measured: a TCP aimed
# lower stops here, with the fingertips pressing the plate into the table)
FINGERTIPS_BELOW_TCP = 0.052


class AlohaLiftPlateExpert(Expert):
    task_name = "aloha_lift_plate"
    clearance = (0.004, 0.008)  # fingertips above the plate's base (m)
    lift = (0.15, 0.18)

    def plan(self, rng):
        env = self.env
        plate = env.task.object_state(env.data)[0]
        frame = TaskFrame(np.asarray(plate[:3], float), yaw_of(plate[3:]))
        across = frame.direction([1, 0, 0])  # the jaws close across the rim
        rot = frame_from_axes(DOWN, across, *env.robot.tcp_axes)
        clearance, lift = rng.uniform(*self.clearance), rng.uniform(*self.lift)
        # the left arm (base at -x) takes the -x rim; the fingers straddle the rim's height
        height = BASE_HALF[2] + FINGERTIPS_BELOW_TCP + clearance  # above the plate's centre
        grasps = [frame.to_world([s * RIM_X, 0, height]) for s in (-1, 1)]

        def both(dz: float, opening: float):
            return keyframe([(g + [0, 0, dz], rot, opening) for g in grasps])

        return [
            both(0.08, OPEN),
            both(0.0, OPEN),
            both(0.0, CLOSED),
            both(lift, CLOSED),
            *[both(lift, CLOSED)] * HOLD_KEYFRAMES,
        ]
