"""Offline training: settings and presets, the loop, and (re-exported) checkpoint loading."""

from kstar_rl.checkpoints import load_checkpoint, load_policy
from kstar_rl.training.loop import Run, build_run, restore, save, train, train_step
from kstar_rl.training.settings import PRESETS, Preset, TrainSettings

__all__ = [
    "PRESETS",
    "Preset",
    "Run",
    "TrainSettings",
    "build_run",
    "load_checkpoint",
    "load_policy",
    "restore",
    "save",
    "train",
    "train_step",
]
