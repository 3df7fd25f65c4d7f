"""How far the kinematic module's joint targets are from the action labels they stand for.

KStar's joint head is trained toward ``target_joint_pos`` and the denoiser toward ``action``;
the reference H_R is FK of the joint head's output, so FK(target joints) should be the label.
`target_errors` measures, over every training window of a store, the TCP position distance
between FK of the target joints and the labelled keyframe (worst arm), for either joint target
(`kstar_rl.data.windows`). ``python bench/kinematic_targets.py`` prints the shares per task.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from kstar_rl.data.replay_buffer import keyframe_replay_buffer
from kstar_rl.data.zarr_storage import ZarrStorage
from kstar_rl.keys import ACTION, TARGET_JOINT_POS
from kstar_rl.robots import Kinematics, make_robot

KEYFRAME_ARM_DIM = 8  # position 3, quaternion 4, gripper 1 (the env's keyframe action)
THRESHOLDS = (0.005, 0.05)  # m: the shares reported (5 mm, 5 cm)


@dataclass(frozen=True)
class TargetErrors:
    """Worst-arm TCP position error (m) of FK(target joints) against the label, per window
    keyframe that is not padding."""

    errors: np.ndarray

    def share_above(self, threshold: float) -> float:
        return float(np.mean(self.errors > threshold)) if len(self.errors) else 0.0

    @property
    def median(self) -> float:
        return float(np.median(self.errors)) if len(self.errors) else 0.0


def target_errors(
    storage: ZarrStorage | str,
    joint_target: str = "label",
    action_source: str = "command",
    chunk: int = 1,
) -> TargetErrors:
    """FK(``target_joint_pos``) against ``action``'s positions over every window of ``storage``
    (history 0: each keyframe with a next one is an anchor once)."""
    if not isinstance(storage, ZarrStorage):
        storage = ZarrStorage(storage, mode="r", cache=True)
    buffer = keyframe_replay_buffer(
        storage,
        batch_size=1,
        history=0,
        chunk=chunk,
        observation_keys=(),
        action_source=action_source,
        joint_target=joint_target,
    )
    sampler = buffer.sampler
    rows, _, action_pad = sampler.windows(storage)
    frames = storage[rows.reshape(-1)].reshape(rows.shape)
    batch = buffer.transform(frames)
    robot = make_robot(storage.attributes["robot"])
    with torch.no_grad():
        fk = Kinematics(robot, dtype=torch.float64)(batch.get(TARGET_JOINT_POS).double())
    reached = fk.tcp_positions  # [B, m, arms, 3]
    label = batch.get(ACTION).double().unflatten(-1, (-1, KEYFRAME_ARM_DIM))[..., :3]
    worst = (reached - label).norm(dim=-1).amax(-1)  # [B, m]
    return TargetErrors(worst[~action_pad].numpy())
