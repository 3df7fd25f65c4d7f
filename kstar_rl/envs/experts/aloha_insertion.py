"""Expert for gym-aloha's insertion. Both grippers come straight down and close across their
object's +-y faces: the right one on the peg's half nearer its base, the left one on the
socket's far half (its open end faces the peg). Both lift; then, re-planned from the observed
poses, the right arm brings the peg level with the socket's axis a few centimetres out and
pushes it in until it meets the pin inside. gym-aloha counts success when the peg touches the
pin."""

from __future__ import annotations

import numpy as np

from kstar_rl.envs.experts.aloha_transfer_cube import ACROSS, UP
from kstar_rl.envs.experts.base import CLOSED, OPEN, Expert, keyframe, toward
from kstar_rl.geometry import frame_from_axes, quaternion_to_matrix
from kstar_rl.keys import OBJECT_STATE, TCP_POSE
from kstar_rl.robots.aloha import FINGER_REACH

PEG_HALF = np.array([0.06, 0.01, 0.01])  # gym-aloha's red_peg
SOCKET_HALF_HEIGHT = 0.022  # its plates: centre 2 cm above the bottom plate's 2 mm half
PIN_HALF_LENGTH = 0.04  # the pin inside the socket, along x from its centre
SOCKET_HALF_LENGTH = 0.06


class AlohaInsertionExpert(Expert):
    task_name = "aloha_insertion"
    tip_clearance = (0.004, 0.008)  # fingertips above the table at the grasps (m)
    peg_grip = (0.008, 0.014)  # right TCP from the peg's centre toward +x (m)
    socket_grip = (-0.035, -0.025)  # left TCP from the socket's centre along x (m)
    above = 0.06  # pre-grasp height (m)
    lift = (0.14, 0.18)  # both objects' rise (m)
    socket_at = ((-0.12, -0.08), (0.46, 0.54))  # where the socket is held, x and y (m)
    stand_off = 0.02  # peg tip outside the socket's mouth before the push (m)
    push = (0.006, 0.012)  # peg tip past the pin's end at the end of the push (m)
    aligned = 0.003  # the peg tip this near the socket's axis before the push (m)
    max_aligns = 3

    def plan(self, rng):
        env = self.env
        self._rng, self._phase, self._aligns, self._command = rng, "align", 0, None
        peg, socket = (env.task.object_state(env.data)[k, :3].copy() for k in (0, 1))
        peg[2], socket[2] = PEG_HALF[2], SOCKET_HALF_HEIGHT  # gym-aloha drops them from 5 cm
        now = [quaternion_to_matrix(p[3:])[:, env.robot.tcp_axes[1]] for p in env.tcp_poses()]
        self._rot = [
            frame_from_axes(-UP, toward(ACROSS, now[k]), *env.robot.tcp_axes) for k in (0, 1)
        ]
        self._peg_grip = np.array([rng.uniform(*self.peg_grip), 0.0, 0.0])
        clear = FINGER_REACH + rng.uniform(*self.tip_clearance)
        right = peg + self._peg_grip + [0.0, 0.0, clear - PEG_HALF[2]]
        left = socket + [rng.uniform(*self.socket_grip), 0.0, clear - SOCKET_HALF_HEIGHT]
        height = rng.uniform(*self.lift)
        held = np.array([*(rng.uniform(*r) for r in self.socket_at), 0.0])
        self._left_held = left + held - socket * [1, 1, 0] + [0.0, 0.0, height]
        # the peg rises to the socket's side, level with it: the alignment is then short
        self._right_lifted = right + [0.0, held[1] - peg[1], height]
        lr, rr = self._rot
        return [
            keyframe([(left + self.above * UP, lr, OPEN), (right + self.above * UP, rr, OPEN)]),
            keyframe([(left, lr, OPEN), (right, rr, OPEN)]),
            keyframe([(left, lr, CLOSED), (right, rr, CLOSED)]),
            keyframe([(self._left_held, lr, CLOSED), (self._right_lifted, rr, CLOSED)]),
        ]

    def act(self, observation):
        if self._plan or self._phase == "done":
            return super().act(observation)
        state = np.asarray(observation[OBJECT_STATE][:2], dtype=np.float64)
        (peg, peg_rot), (socket, socket_rot) = ((p[:3], quaternion_to_matrix(p[3:])) for p in state)
        tip = peg + peg_rot @ [-PEG_HALF[0], 0.0, 0.0]  # the peg's free end, as it hangs
        tcp = np.asarray(observation[TCP_POSE][1, :3], dtype=np.float64)
        axis = socket_rot[:, 0]  # the socket's open end lies along its +x
        pin_end = socket + PIN_HALF_LENGTH * axis
        out = pin_end + (SOCKET_HALF_LENGTH - PIN_HALF_LENGTH + self.stand_off) * axis
        off_axis = (tip - out) - np.dot(tip - out, axis) * axis
        aligned = self._aligns > 0 and np.linalg.norm(off_axis) < self.aligned
        if aligned or self._aligns == self.max_aligns:
            target, self._phase = pin_end - self._rng.uniform(*self.push) * axis, "done"
        else:  # closed loop: each move corrects what the arm's tracking left of the last
            target, self._aligns = out, self._aligns + 1
        # move the peg tip onto ``target``: from the last command once there is one, so the
        # arm's steady tracking error is corrected too
        base = tcp if self._command is None else self._command
        self._command = base + target - tip
        left = (self._left_held, self._rot[0], CLOSED)
        return keyframe([left, (self._command, self._rot[1], CLOSED)])
