"""How a store's keys are named in a LeRobot dataset, both ways.

``action`` stays ``action`` (the keyframe action being executed at each frame), ``rgb/<camera>``
becomes the video feature ``observation.images.<camera>``, ``time`` stays ``time`` (float64,
beside LeRobot's float32 ``timestamp``), and every other key ``a/b`` becomes
``observation.a.b`` (``joint_pos`` -> ``observation.joint_pos``, ``depth/front`` ->
``observation.depth.front``).
"""

from __future__ import annotations

from kstar_rl.data import layout
from kstar_rl.keys import ACTION, RGB, TIME

IMAGES = "observation.images."
PLAIN = (ACTION, TIME)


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
