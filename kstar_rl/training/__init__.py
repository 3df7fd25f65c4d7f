"""Offline training: settings and presets, the loop and its runs (checkpoints and loading a
policy: `kstar_rl.checkpoints`)."""

from kstar_rl.training.loop import (
    TrainingRun,
    build_run,
    restore_run,
    save_run,
    train,
    train_step,
)
from kstar_rl.training.settings import PRESETS, Preset, TrainSettings

__all__ = [
    "PRESETS",
    "Preset",
    "TrainSettings",
    "TrainingRun",
    "build_run",
    "restore_run",
    "save_run",
    "train",
    "train_step",
]
