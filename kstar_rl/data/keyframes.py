"""Keyframe discovery from a dense demonstration (the PerAct2 rule, adapted to 50 Hz control).

PerAct2 marks frame i a keyframe when either gripper's open/close state changes, at the last
frame, or when both arms are stopped: every arm joint velocity within ``velocity_threshold``
and the gripper state unchanged over frames i-2..i+1, with a debounce; an adjacent
second-to-last keyframe is dropped. On this project's smooth (minimum-jerk) 50 Hz trajectories
the literal rule fires every debounce period of each slow phase (30 keyframes for a 4-keyframe
lift_ball demo), so stops are taken per maximal run of stopped frames instead:

- a run's keyframe is its last frame at rest (speed <= ``rest_threshold``), or its slowest
  frame when none is; a gripper change splits runs (the i-2..i+1 window), so a grasp gives one
  keyframe on arrival and one when the gripper has closed;
- a stop that barely moved from the previous keyframe (``min_motion`` rad) with the same
  gripper state is dropped, and so is one followed by a keyframe of the same gripper state
  within ``min_motion`` (a transient stop, e.g. the jolt of a release);
- the last frame is always a keyframe; the adjacent second-to-last one is dropped.

Measured against the keyframes the experts commanded: docs/data.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kstar_rl.keys import GRIPPER_COMMAND, JOINT_POS, JOINT_VEL

# the dense keys discovery reads, in `discover_keyframes`' order (an episode without them
# needs explicit keyframes)
KEYFRAME_KEYS = (JOINT_VEL, JOINT_POS, GRIPPER_COMMAND)


@dataclass(frozen=True)
class KeyframeRule:
    velocity_threshold: float = 0.1  # rad/s, PerAct2's "stopped"
    rest_threshold: float = 0.01  # rad/s, "at rest" inside a stopped run
    min_motion: float = 0.01  # rad, joint change that makes a stop a new keyframe


def discover_keyframes(
    joint_vel: np.ndarray,
    joint_pos: np.ndarray,
    gripper_state: np.ndarray,
    rule: KeyframeRule | None = None,
) -> np.ndarray:
    """Keyframe frame indices (int64, increasing, excluding frame 0) of one episode.

    Args:
        joint_vel, joint_pos: [T, n_joints] arm joint velocities and positions.
        gripper_state: [T, n_arms] gripper open/close state (commanded, so binary).
    """
    rule = rule or KeyframeRule()
    joint_vel = np.asarray(joint_vel, dtype=np.float64)
    joint_pos = np.asarray(joint_pos, dtype=np.float64)
    gripper = np.asarray(gripper_state) >= 0.5
    n = len(joint_vel)
    if n == 0 or joint_pos.shape[0] != n or gripper.shape[0] != n:
        raise ValueError(
            "joint_vel, joint_pos and gripper_state must share a non-empty time axis, got "
            f"{joint_vel.shape}, {joint_pos.shape}, {gripper.shape}"
        )
    if n == 1:
        return np.zeros(0, dtype=np.int64)
    speed = np.abs(joint_vel).max(axis=1)
    steady = np.ones(n, dtype=bool)
    for offset in (-2, -1, 1):
        neighbour = np.clip(np.arange(n) + offset, 0, n - 1)
        steady &= np.all(gripper[neighbour] == gripper, axis=1)
    stopped = (speed <= rule.velocity_threshold) & steady

    def same(a: int, b: int) -> bool:
        moved = np.max(np.abs(joint_pos[a] - joint_pos[b])) >= rule.min_motion
        return not moved and bool(np.array_equal(gripper[a], gripper[b]))

    candidates = []
    for start, stop in _runs(stopped):
        run = np.arange(start, stop)
        at_rest = run[speed[run] <= rule.rest_threshold]
        candidates.append(int(at_rest[-1] if len(at_rest) else run[np.argmin(speed[run])]))
    keyframes: list[int] = []
    previous = 0
    for k, frame in enumerate(candidates):
        if frame == 0 or frame == n - 1 or same(frame, previous):
            continue
        following = candidates[k + 1] if k + 1 < len(candidates) else n - 1
        if same(frame, following):
            continue
        keyframes.append(frame)
        previous = frame
    keyframes.append(n - 1)
    if len(keyframes) > 1 and keyframes[-2] == keyframes[-1] - 1:
        keyframes.pop(-2)
    return np.asarray(keyframes, dtype=np.int64)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every maximal run of True."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))
