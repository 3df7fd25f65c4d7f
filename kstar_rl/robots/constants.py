"""Robot constants chosen by this project, recorded in one place.

Everything that can be read from a robot's description (joints, limits, link offsets, the home
posture, the finger geometry) is read from it at run time; only the choices below are ours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARMS: tuple[str, str] = ("left", "right")

# Height of the table surface in the Panda scenes (RLBench's value); the Panda bases stand on it.
PANDA_TABLE_HEIGHT = 0.752


@dataclass(frozen=True)
class BasePose:
    """A robot base placed on the table: world position (m) and a rotation about world z (rad)."""

    position: tuple[float, float, float]
    yaw: float = 0.0

    def quaternion(self) -> np.ndarray:
        """Unit quaternion (w, x, y, z) of the base orientation."""
        return np.array([np.cos(self.yaw / 2), 0.0, 0.0, np.sin(self.yaw / 2)])


# Two Panda arms at the far edge of the table (x < 0), facing +x, side by side: the right arm on
# the -y side, the left arm on the +y side, as in RLBench2. Its exact poses are not recoverable;
# these keep every task region of docs/tasks.md within reach of both arms.
PANDA_BASE_POSES: dict[str, BasePose] = {
    "left": BasePose((-0.35, 0.30, PANDA_TABLE_HEIGHT)),
    "right": BasePose((-0.35, -0.30, PANDA_TABLE_HEIGHT)),
}

# PerAct2 workspace bounds in the world frame (rows: lower, upper), used to normalise positions
# in graph features and to reject targets.
PANDA_WORKSPACE = np.array([[-0.3, -0.5, 0.6], [0.7, 0.5, 1.6]])

# ALOHA keeps gym-aloha's own frame (table top at z = 0, arms at x = -/+0.469, y = 0.5). The
# workspace box spans the table top between the arms and 0.6 m above it.
ALOHA_WORKSPACE = np.array([[-0.5, 0.1, 0.0], [0.5, 0.9, 0.6]])

# Position-actuator gains for the Panda (the URDF has none). Stiffness (N m/rad) and damping
# (N m s/rad) per joint, in the order of the URDF's arm joints; force limits come from the URDF's
# effort limits. Values held the home posture to 0.025 rad under gravity in a trial.
PANDA_ARM_KP = (4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0)
PANDA_ARM_KV = (450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0)
# Reflected rotor inertia (kg m^2) of each arm joint: keeps the stiff servos stable at 2 ms steps.
PANDA_ARM_ARMATURE = 0.1
PANDA_FINGER_KP = 1000.0
PANDA_FINGER_KV = 30.0
