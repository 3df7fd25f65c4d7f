"""LeRobot's dataset format (parquet frames, mp4 videos, ``meta/info.json``), both ways:
`import_lerobot` into a demonstration store, `export_lerobot` out of one. Needs the
``lerobot`` extra (pyarrow, PyAV)."""

from kstar_rl.data.lerobot.export import export_lerobot
from kstar_rl.data.lerobot.folder import LeRobotFolder, LeRobotFormatError
from kstar_rl.data.lerobot.importing import ImportReport, import_lerobot
from kstar_rl.data.lerobot.mapping import ColumnSlice, LeRobotMapping

__all__ = [
    "ColumnSlice",
    "ImportReport",
    "LeRobotFolder",
    "LeRobotFormatError",
    "LeRobotMapping",
    "export_lerobot",
    "import_lerobot",
]
