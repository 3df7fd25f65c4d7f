"""`LeRobotMapping`: where a foreign LeRobot dataset keeps what a demonstration store needs.

A store needs arm joint angles (``robot.joint_names`` order), gripper openings (0 closed, 1
open) and the commanded gripper state per frame; the importer derives the rest: joint
velocities (finite differences at the dataset's fps unless a column has them), TCP poses (the
library robot's forward kinematics), keyframes (the store's keyframe rule) and the keyframe
action. ``ColumnSlice`` picks values out of one column (LeRobot packs both arms, grippers
included, into ``observation.state``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from kstar_rl.keys import ACTION


@dataclass(frozen=True)
class ColumnSlice:
    """``column[:, indices]`` of a per-frame feature (all of it when ``indices`` is None)."""

    column: str
    indices: tuple[int, ...] | None = None

    def read(self, frames: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.column not in frames:
            raise KeyError(f"the dataset has no column {self.column!r} (have {sorted(frames)})")
        values = np.asarray(frames[self.column], dtype=np.float64)
        values = values.reshape(len(values), -1)
        if self.indices is None:
            return values
        bad = [i for i in self.indices if not -values.shape[1] <= i < values.shape[1]]
        if bad:
            raise IndexError(
                f"indices {bad} out of range for {self.column!r} of width {values.shape[1]}"
            )
        return values[:, list(self.indices)]


@dataclass(frozen=True)
class LeRobotMapping:
    """How to read a foreign LeRobot dataset into a store.

    Args:
        robot: the library robot the joints belong to (its FK gives the TCP poses).
        joint_pos: the arm joint angles, in the robot's ``joint_names`` order.
        gripper: one value per arm, the measured gripper.
        gripper_range: the dataset's (closed, open) gripper values, mapped to openings 0 and 1.
        gripper_command: the commanded gripper per arm (e.g. in ``action``), in the same units;
            None: the measured opening thresholded at one half.
        joint_vel: the arm joint velocities; None: finite differences of ``joint_pos``.
        images: store camera name -> the dataset's video or image feature.
        image_size: resize every camera to this square size (None: keep the dataset's).
        task: the store's task name.
    """

    robot: str
    joint_pos: ColumnSlice
    gripper: ColumnSlice
    gripper_range: tuple[float, float] = (0.0, 1.0)
    gripper_command: ColumnSlice | None = None
    joint_vel: ColumnSlice | None = None
    images: Mapping[str, str] = field(default_factory=dict)
    image_size: int | None = None
    task: str = "lerobot"

    def __post_init__(self):
        closed, opened = self.gripper_range
        if closed == opened:
            raise ValueError(
                f"gripper_range must name two different values, got {self.gripper_range}"
            )
        if self.image_size is not None and self.image_size < 1:
            raise ValueError(f"image_size must be >= 1, got {self.image_size}")

    def openings(self, raw: np.ndarray) -> np.ndarray:
        closed, opened = self.gripper_range
        return np.clip((raw - closed) / (opened - closed), 0.0, 1.0)

    @classmethod
    def aloha(
        cls, cameras: tuple[str, ...] = ("top",), image_size: int | None = None, task: str = "aloha"
    ):
        """LeRobot's ALOHA datasets (``lerobot/aloha_sim_*``, gym-aloha's layout):
        ``observation.state`` and ``action`` hold, per arm, six joints then a gripper
        normalised to 0 (closed) ... 1 (open); cameras are ``observation.images.<name>``."""
        return cls(
            robot="aloha",
            joint_pos=ColumnSlice("observation.state", (*range(0, 6), *range(7, 13))),
            gripper=ColumnSlice("observation.state", (6, 13)),
            gripper_command=ColumnSlice(ACTION, (6, 13)),  # LeRobot's column name is ours
            images={name: f"observation.images.{name}" for name in cameras},
            image_size=image_size,
            task=task,
        )
