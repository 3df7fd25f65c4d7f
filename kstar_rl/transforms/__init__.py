"""TorchRL transforms of the policy's inputs: keyframe history, robot-graph features, min-max,
instruction features."""

from kstar_rl.transforms.graph_features import (
    GRAPH_NODES_KEY,
    JOINTS_KEY,
    RobotGraphFeatures,
)
from kstar_rl.transforms.history import KeyframeHistory, frame_ranks_from_spec
from kstar_rl.transforms.instruction import TEXT_FEATURES_KEY, InstructionFeatures
from kstar_rl.transforms.normalize import MinMaxNormalize

__all__ = [
    "GRAPH_NODES_KEY",
    "JOINTS_KEY",
    "TEXT_FEATURES_KEY",
    "InstructionFeatures",
    "KeyframeHistory",
    "MinMaxNormalize",
    "RobotGraphFeatures",
    "frame_ranks_from_spec",
]
