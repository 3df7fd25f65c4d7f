"""How a store's keys are named in a LeRobot dataset, both ways.

``action`` stays ``action`` (the keyframe action being executed at each frame), ``rgb/<camera>``
becomes the video feature ``observation.images.<camera>``, ``time`` stays ``time`` (float64,
beside LeRobot's float32 ``timestamp``), and every other key ``a/b`` becomes
``observation.a.b`` (``joint_pos`` -> ``observation.joint_pos``, ``depth/front`` ->
``observation.depth.front``).

Numeric features are one-dimensional in LeRobot's sense (a frame of shape ``[2, 7]`` is a
feature of shape ``[14]``), each element named (`element_names`): LeRobot's policies and
normalisers read vectors, and the names say what each element is.
"""

from __future__ import annotations

import numpy as np

from kstar_rl.data import layout
from kstar_rl.keys import (
    ACTION,
    GRIPPER,
    GRIPPER_COMMAND,
    JOINT_COMMAND,
    JOINT_POS,
    JOINT_VEL,
    OBJECT_STATE,
    RGB,
    TCP_POSE,
    TIME,
)

IMAGES = "observation.images."
PLAIN = (ACTION, TIME)
POSE = ("x", "y", "z", "qw", "qx", "qy", "qz")  # position, then MuJoCo's w-first quaternion


def lerobot_name(path: str) -> str:
    """A store path (``"rgb/front"``) -> its LeRobot feature name."""
    parts = path.split("/")
    if parts[0] == RGB and len(parts) == 2:
        return IMAGES + parts[1]
    if path in PLAIN:
        return path
    return "observation." + ".".join(parts)


def is_video(path: str) -> bool:
    return lerobot_name(path).startswith(IMAGES)


def store_paths(names: dict[str, str]) -> dict[str, str]:
    """``{store path: LeRobot name}`` (as an export records it) -> ``{LeRobot name: path}``,
    checking every path is a valid store key."""
    for path in names:
        layout.key_to_path(layout.path_to_key(path))
    return {name: path for path, name in names.items()}


def element_names(
    path: str, shape: tuple[int, ...], joint_names: tuple[str, ...], arm_names: tuple[str, ...]
) -> list[str]:
    """The name of every element of a flattened frame of ``path`` (row-major order): joints
    by the robot's joint names, per-arm values by arm (``left.x`` ... ``left.gripper``),
    anything else by its index (``"3_12"`` for element ``[3, 12]``)."""
    size = int(np.prod(shape, dtype=np.int64))
    per_arm = [f"{arm}.{c}" for arm in arm_names for c in (*POSE, GRIPPER)]
    known = {
        JOINT_POS: list(joint_names),
        JOINT_VEL: list(joint_names),
        JOINT_COMMAND: list(joint_names),
        GRIPPER: list(arm_names),
        GRIPPER_COMMAND: list(arm_names),
        TCP_POSE: [f"{arm}.{c}" for arm in arm_names for c in POSE],
        ACTION: per_arm,
        OBJECT_STATE: [f"object{i}.{c}" for i in range(size // len(POSE)) for c in POSE],
    }.get(path)
    if known is not None and len(known) == size:
        return known
    return ["_".join(str(i) for i in index) for index in np.ndindex(*shape)] or ["0"]
