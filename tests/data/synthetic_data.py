"""Synthetic episodes for the data tests (no physics needed)."""

from __future__ import annotations

import numpy as np

ATTRIBUTES = {"robot": "panda", "task": "lift_ball", "control_rate": 50}


def synthetic_episode(rng: np.random.Generator, length: int, n_joints: int = 4) -> dict:
    """Frames with the keys keyframe discovery reads, plus an image and a nested key."""
    return {
        "joint_pos": rng.normal(size=(length, n_joints)).astype(np.float32),
        "joint_vel": rng.normal(size=(length, n_joints)).astype(np.float32),
        "gripper_command": (rng.random((length, 2)) > 0.5).astype(np.float32),
        "tcp_pose": rng.normal(size=(length, 2, 7)).astype(np.float32),
        "gripper": rng.random((length, 2)).astype(np.float32),
        "action": rng.normal(size=(length, 16)).astype(np.float32),  # the command sent
        "joint_command": rng.normal(size=(length, n_joints)).astype(np.float32),  # its IK
        "joint_vel_sign": rng.random(length) > 0.5,
        "rgb": {"front": rng.integers(0, 255, (length, 8, 8, 3), dtype=np.uint8)},
        "time": np.arange(length, dtype=np.float64) * 0.02,
    }


def evenly_spaced_keyframes(length: int, count: int) -> np.ndarray:
    return np.unique(np.linspace(0, length - 1, count + 1).round().astype(np.int64))[1:]
