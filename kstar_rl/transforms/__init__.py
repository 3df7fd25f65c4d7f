"""TorchRL transforms of the policy's inputs: keyframe history, robot-graph features, min-max."""

from kstar_rl.transforms.graph_features import (
    GRAPH_NODES_KEY,
    JOINTS_KEY,
    RobotGraphFeatures,
)
from kstar_rl.transforms.history import KeyframeHistory, frame_ranks_from_spec
from kstar_rl.transforms.normalize import MinMaxNormalize

__all__ = [
    "GRAPH_NODES_KEY",
    "JOINTS_KEY",
    "KeyframeHistory",
    "MinMaxNormalize",
    "RobotGraphFeatures",
    "frame_ranks_from_spec",
]
