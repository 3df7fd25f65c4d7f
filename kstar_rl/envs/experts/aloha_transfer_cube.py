"""Expert for gym-aloha's transfer cube. The right gripper comes straight down on the cube and
closes on its +-y faces, holding it by the half nearer its own base, and lifts it to a meeting
point above the table's centre. The left gripper, horizontal as at home, waits beside that
point, moves in where the cube actually is (re-planned from the observation) with its fingertips
short of the right fingers, and closes on the free half. gym-aloha counts success the moment
the left finger holds the cube off the table.

The ViperX fingers reach 6 cm past the library's TCP (the midpoint of the finger bodies), so
the TCP stays that far back from the table and from the other gripper's fingers."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe, toward
from kstar_rl.geometry import frame_from_axes, quaternion_to_matrix
from kstar_rl.keys import OBJECT_STATE
from kstar_rl.robots.aloha import FINGER_HALF_WIDTH, FINGER_REACH

UP = np.array([0.0, 0.0, 1.0])
ALONG = np.array([1.0, 0.0, 0.0])  # from the left base toward the right one
ACROSS = np.array([0.0, 1.0, 0.0])
CUBE_HALF = 0.02  # gym-aloha's red_box


class AlohaTransferCubeExpert(Expert):
    task_name = "aloha_transfer_cube"
    tip_clearance = (0.004, 0.008)  # right fingertips above the table at the grasp (m)
    right_shift = (0.028, 0.032)  # right TCP from the cube's centre toward its base (m)
    above = 0.06  # pre-grasp height above the grasp (m)
    meet = ((-0.02, 0.02), (0.46, 0.54), (0.20, 0.24))  # meeting point box, cube centre (m)
    wait = 0.08  # the left gripper's wait short of its hold (m)
    tip_gap = (0.004, 0.008)  # left fingertips short of the right fingers' edge (m)

    def plan(self, rng):
        env = self.env
        self._rng, self._phase = rng, "meet"
        cube = env.task.object_state(env.data)[0, :3].copy()
        cube[2] = CUBE_HALF  # gym-aloha drops it from 5 cm onto the table top (z = 0)
        self._meet = np.array([rng.uniform(*r) for r in self.meet])
        # gym-aloha's cube never turns (yaw 0): both grippers squeeze its +-y faces; the right
        # one points down (its last joint turns the fingers), the left one along +x as at home
        now = [quaternion_to_matrix(p[3:])[:, env.robot.tcp_axes[1]] for p in env.tcp_poses()]
        self._right_rot = frame_from_axes(-UP, toward(ACROSS, now[1]), *env.robot.tcp_axes)
        self._left_rot = frame_from_axes(ALONG, toward(ACROSS, now[0]), *env.robot.tcp_axes)
        self._shift = rng.uniform(*self.right_shift)
        height = FINGER_REACH + rng.uniform(*self.tip_clearance) - CUBE_HALF
        self._hold = np.array([self._shift, 0.0, height])  # right TCP from the cube's centre
        grasp = cube + self._hold
        right = self._right_rot
        left_idle = (env.tcp_poses()[0, :3], self._left_rot, OPEN)
        left_wait = (self._left_hold(self._meet) - self.wait * ALONG, self._left_rot, OPEN)
        return [
            keyframe([left_idle, (grasp + self.above * UP, right, OPEN)]),
            keyframe([left_idle, (grasp, right, OPEN)]),
            keyframe([left_idle, (grasp, right, CLOSED)]),
            keyframe([left_wait, (self._meet + self._hold, right, CLOSED)]),
        ]

    def act(self, observation):
        if self._plan or self._phase == "done":
            return super().act(observation)
        cube = np.asarray(observation[OBJECT_STATE][0, :3], dtype=np.float64)
        hold = self._left_hold(cube)
        right = (self._meet + self._hold, self._right_rot, CLOSED)
        self._phase = "done"
        self._plan = [
            keyframe([(hold, self._left_rot, OPEN), right]),
            keyframe([(hold, self._left_rot, CLOSED), right]),
        ]
        return super().act(observation)

    def _left_hold(self, cube: np.ndarray) -> np.ndarray:
        """The left TCP that puts its fingertips short of the right fingers' near edge."""
        edge = self._shift - FINGER_HALF_WIDTH  # the right fingers start this far past the centre
        return cube + (edge - self._rng.uniform(*self.tip_gap) - FINGER_REACH) * ALONG
