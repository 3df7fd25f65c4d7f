"""`LeRobotMapping`: where a foreign LeRobot dataset keeps what a demonstration store needs.

A store needs arm joint angles (``robot.joint_names`` order), gripper openings (0 closed, 1
open) and the commanded gripper state per frame; the importer derives the rest: joint
velocities (finite differences at the dataset's fps unless a column has them), TCP poses (the
library robot's forward kinematics), keyframes (the store's keyframe rule) and the keyframe
action. ``ColumnSlice`` picks values out of one column (LeRobot packs both arms, grippers
included, into ``observation.state``).

A mapping is also a YAML file of the same fields (`LeRobotMapping.from_file`); the shipped
presets are in ``mappings/`` beside this file (``aloha``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import yaml

from kstar_rl.keys import GRIPPER, GRIPPER_COMMAND, JOINT_POS, JOINT_VEL

PRESETS = Path(__file__).with_name("mappings")
SLICES = (JOINT_POS, GRIPPER, GRIPPER_COMMAND, JOINT_VEL)  # the fields that are column slices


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
    def from_dict(cls, values: Mapping) -> LeRobotMapping:
        """A mapping from plain values (a YAML file's): column slices as ``{column, indices}``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown mapping fields {unknown}; a mapping has {sorted(known)}")
        required = {f.name for f in fields(cls) if f.default is MISSING}
        required -= {f.name for f in fields(cls) if f.default_factory is not MISSING}
        missing = sorted(required - set(values))
        if missing:
            raise ValueError(f"a mapping needs {missing}")
        out = dict(values)
        for name in SLICES:
            if out.get(name) is not None:
                out[name] = _column_slice(name, out[name])
        if "gripper_range" in out:
            out["gripper_range"] = tuple(float(v) for v in out["gripper_range"])
        out["images"] = dict(out.get("images") or {})
        return cls(**out)

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> LeRobotMapping:
        """A mapping from a YAML file, or a shipped preset by name (``"aloha"``)."""
        file = Path(path)
        if not file.suffix and (PRESETS / f"{path}.yaml").is_file():
            file = PRESETS / f"{path}.yaml"
        if not file.is_file():
            presets = sorted(p.stem for p in PRESETS.glob("*.yaml"))
            raise FileNotFoundError(
                f"no mapping file {os.fspath(path)!r} (a YAML file, or a preset: {presets})"
            )
        values = yaml.safe_load(file.read_text())
        if not isinstance(values, Mapping):
            raise ValueError(f"{file}: a mapping file holds the mapping's fields, got {values!r}")
        try:
            return cls.from_dict(values)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{file}: {error}") from error

    def with_cameras(self, cameras: tuple[str, ...]) -> LeRobotMapping:
        """The same mapping reading ``observation.images.<name>`` for each of ``cameras``."""
        return replace(self, images={name: f"observation.images.{name}" for name in cameras})

    @classmethod
    def aloha(
        cls, cameras: tuple[str, ...] = ("top",), image_size: int | None = None, task: str = "aloha"
    ):
        """LeRobot's ALOHA datasets (``lerobot/aloha_sim_*``, gym-aloha's layout), the shipped
        preset ``mappings/aloha.yaml``."""
        preset = cls.from_file("aloha").with_cameras(cameras)
        return replace(preset, image_size=image_size, task=task)


def _column_slice(name: str, value) -> ColumnSlice:
    if isinstance(value, str):
        return ColumnSlice(value)
    if not isinstance(value, Mapping) or "column" not in value:
        raise ValueError(f"{name} must be a column name or {{column, indices}}, got {value!r}")
    extra = sorted(set(value) - {"column", "indices"})
    if extra:
        raise ValueError(f"{name}: unknown keys {extra} (a column slice has column, indices)")
    indices = value.get("indices")
    return ColumnSlice(
        str(value["column"]), None if indices is None else tuple(int(i) for i in indices)
    )
