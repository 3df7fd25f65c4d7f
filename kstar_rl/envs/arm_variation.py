"""Varied arm configurations: the regime KStar's joint structure is meant for.

By default every episode starts from the robot's home posture and every keyframe's IK is seeded
from the current joints, so the joints at a keyframe follow from the hand poses and the joint
state tells a policy nothing its end-effector history does not. Two options, accepted by every
task of the library's own env (`make_task(name, start_posture=..., ik_posture=...)`) and off by
default, break that:

- ``start_posture``: each episode starts from home plus a uniform draw in [-v, v] rad per arm
  joint (clipped to the joint limits);
- ``ik_posture``: each episode's IK is pulled toward its own posture, home plus a uniform draw in
  [-v, v] rad per joint (`KeyframeEnv.set_ik_posture`; on arms with more than six joints it picks
  among redundant solutions), so one hand pose is reached through different arm configurations.

Both draws come from the env's seeded generator after the task has placed its objects, so a
seed's scene is the same with and without them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kstar_rl.robots import BimanualRobot

OPTIONS = ("start_posture", "ik_posture")


@dataclass(frozen=True)
class ArmVariation:
    start_posture: float = 0.0  # rad, half-width of each joint's draw around home
    ik_posture: float = 0.0  # rad, half-width of the episode's IK posture draw

    def __post_init__(self):
        for name in OPTIONS:
            value = getattr(self, name)
            bad = isinstance(value, bool) or not isinstance(value, int | float)
            if bad or not 0 <= value < float("inf"):
                raise ValueError(f"{name} must be a finite number of radians >= 0, got {value!r}")

    @property
    def active(self) -> bool:
        return bool(self.start_posture or self.ik_posture)

    def draw(
        self, rng: np.random.Generator, robot: BimanualRobot
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(start joints or None, IK posture or None) for one episode."""
        low, high = np.asarray(robot.joint_limits, dtype=np.float64).T
        home = np.asarray(robot.home, dtype=np.float64)

        def around(width: float) -> np.ndarray | None:
            if not width:
                return None
            return np.clip(home + rng.uniform(-width, width, home.shape), low, high)

        return around(self.start_posture), around(self.ik_posture)
