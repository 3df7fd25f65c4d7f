"""Keyframe training windows: a TorchRL sampler and the transform that shapes its samples.

A training sample is anchored at a keyframe observation (the episode's first frame counts as
keyframe 0): the observations of the anchor and of its ``history`` previous keyframes, and as
targets the next ``chunk`` keyframes' actions and joint angles. At episode edges the window
repeats the first keyframe (history) or the last one (targets), the way ``CatFrames`` pads,
and says so in ``history_is_pad`` / ``action_is_pad``. With ``anchor_last`` the episode's last
keyframe is an anchor too, and its targets are that keyframe itself, not padding: the
demonstration ends holding its last command, which a task that scores a hold (aloha_lift_plate
keeps the plate up for 3 s) needs the policy to learn; without it the final state is never
seen as an observation.

`KeyframeWindowSampler` returns ``[B, history + 1 + chunk]`` storage rows with the two masks in
its info (which ``TensorDictReplayBuffer`` writes into the sample); `KeyframeWindow` turns the
``[B, W]`` frames into the ``[B]`` sample the loss reads. `keyframe_replay_buffer` wires both.

Timeline (history 2, chunk 2; k = the anchor keyframe)::

    frames:   K[k-2]  K[k-1]  K[k]  |  K[k+1]  K[k+2]  |  K[k+1]-lag  K[k+2]-lag
    sample:   ("observation", key)[:, 0..2]  |  target_joint_pos[:, 0..1]  |  action[:, 0..1]

Action labels (``action_source``): ``"command"`` (default) is the keyframe the expert sent that
brought the arms to rest at the target keyframe, read from the stored per-frame ``action``
`COMMAND_LAG` frames before it (the discovered keyframe lies up to ~5 frames past the command's
end, and every command runs for 25 frames or more). ``"measured"`` is the TCP pose reached
there, with the gripper command: equal to the command in free motion, but short of it wherever
a hand presses on something (push_box's strokes end ~3 cm short of their targets, and a policy
that replays reached poses pushes with no force).

Joint targets (``joint_target``): ``"label"`` (default) are joints whose forward kinematics is
the action label: with commanded labels the store's ``joint_command`` read at the same lagged
frame as the command (the IK solution the controller executed for it), with measured labels the
joints measured at the target keyframe. ``"measured"`` is always the measured joints, which
miss a commanded label wherever a hand presses on something (kept for comparison: docs/results/
kinematic_targets.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.data.replay_buffers.samplers import Sampler
from torchrl.envs.transforms import Transform

from kstar_rl.keys import (
    ACTION,
    ACTION_IS_PAD,
    DENSE_OBSERVATION_KEYS,
    GRIPPER_COMMAND,
    HISTORY_IS_PAD,
    IMAGE_MODALITIES,
    JOINT_COMMAND,
    JOINT_POS,
    OBSERVATION,
    TARGET_JOINT_POS,
    TCP_POSE,
)

ACTION_SOURCES = ("command", "measured")
JOINT_TARGETS = ("label", "measured")
COMMAND_LAG = 8  # frames (0.16 s at 50 Hz): > the keyframe rule's offset, < any command's length


class KeyframeWindowSampler(Sampler):
    """Uniform samples of keyframe windows from a storage that knows its keyframes.

    Args:
        history: previous keyframe observations per sample (n; 0, 1, 2 ...).
        chunk: future keyframe actions per sample (m >= 1).
        shard: ``(index, count)``: sample only episodes ``e`` with ``e % count == index``, so
            that each of ``count`` data-parallel ranks reads its own part of the store.
        command_lag: when set, each row also holds, per target keyframe ``f``, the frame
            ``max(f - command_lag, episode start)`` (``[B, n+1+2m]``): where `KeyframeWindow`
            reads the commanded action.
        anchor_last: also anchor at each episode's last keyframe, with every target that
            keyframe (``action_is_pad`` False: holding is what the demonstration does there).
        held_out: episode indices never sampled (a validation split's episodes).
        only: when given, sample only these episode indices (the validation split itself).
        start_weight: how much more often a window anchored at an episode's start is drawn
            than any other (1: uniform). The start window is the one whose targets depend most
            on the scene (the first reach); in a long episode it is a small share of the rest.

    The storage needs ``n_episodes``, ``episode_bounds(e)``, ``keyframes(e)`` and ``revision``
    (a `ZarrStorage` has them). The window table is rebuilt when the revision changes.
    """

    def __init__(
        self,
        history: int = 2,
        chunk: int = 2,
        shard: tuple[int, int] = (0, 1),
        command_lag: int | None = COMMAND_LAG,
        anchor_last: bool = False,
        held_out: Sequence[int] = (),
        only: Sequence[int] | None = None,
        start_weight: float = 1.0,
    ):
        super().__init__()
        if history < 0 or chunk < 1:
            raise ValueError(f"history must be >= 0 and chunk >= 1, got {history}, {chunk}")
        index, count = (int(v) for v in shard)
        if count < 1 or not 0 <= index < count:
            raise ValueError(f"shard must be (index, count) with 0 <= index < count, got {shard}")
        if command_lag is not None and command_lag < 0:
            raise ValueError(f"command_lag must be >= 0 or None, got {command_lag}")
        if (
            isinstance(start_weight, bool)
            or not isinstance(start_weight, int | float)
            or not start_weight > 0
        ):
            raise ValueError(f"start_weight must be a number > 0, got {start_weight!r}")
        self.history, self.chunk = int(history), int(chunk)
        self.shard = (index, count)
        self.command_lag = command_lag
        self.anchor_last = bool(anchor_last)
        self.held_out = frozenset(int(e) for e in held_out)
        self.only = None if only is None else frozenset(int(e) for e in only)
        self.start_weight = float(start_weight)
        self._weights: torch.Tensor | None = None  # [A], set with the window table
        self._table: tuple | None = None
        self._table_key: tuple | None = None

    @property
    def window(self) -> int:
        extra = 0 if self.command_lag is None else self.chunk
        return self.history + 1 + self.chunk + extra

    def windows(self, storage) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """All windows: rows ``[A, W]``, ``history_is_pad [A, n+1]``, ``action_is_pad [A, m]``."""
        key = (id(storage), len(storage), storage.revision)
        if self._table_key != key:
            self._table = self._build(storage)
            self._table_key = key
        return self._table

    def weights(self, storage) -> torch.Tensor:
        """Each window's sampling weight ``[A]``: ``start_weight`` where the anchor is an
        episode's start, 1 elsewhere."""
        self.windows(storage)
        return self._weights

    def _build(self, storage) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        n, m = self.history, self.chunk
        rows, history_pad, action_pad, at_start = [], [], [], []
        for episode in self.episodes(storage):
            start, _ = storage.episode_bounds(episode)
            keyframes = storage.keyframes(episode)
            sequence = np.concatenate([[start], keyframes[keyframes > start]]).astype(np.int64)
            last = len(sequence) - 1
            # every keyframe with a next one is an anchor; the last one too with anchor_last
            for j in range(last + 1 if self.anchor_last else last):
                past = np.arange(j - n, j + 1)
                future = np.arange(j + 1, j + 1 + m)
                holds = j == last  # the targets are the anchor itself, a real label
                frames = sequence[np.concatenate([past.clip(0), future.clip(max=last)])]
                if self.command_lag is not None:
                    targets = frames[n + 1 :]
                    frames = np.concatenate([frames, np.maximum(targets - self.command_lag, start)])
                rows.append(frames)
                history_pad.append(past < 0)
                action_pad.append((future > last) & (not holds))
                at_start.append(j == 0)
        if not rows:
            raise RuntimeError(
                f"shard {self.shard} of the storage ({storage.n_episodes} episodes) holds no "
                "keyframe window (no episode with keyframes)"
            )
        self._weights = torch.where(torch.tensor(at_start), self.start_weight, 1.0).double()
        return (
            torch.as_tensor(np.stack(rows)),
            torch.as_tensor(np.stack(history_pad)),
            torch.as_tensor(np.stack(action_pad)),
        )

    def episodes(self, storage) -> list[int]:
        """The episodes this sampler draws from: its shard, less ``held_out``, within ``only``."""
        index, count = self.shard
        return [
            e
            for e in range(index, storage.n_episodes, count)
            if e not in self.held_out and (self.only is None or e in self.only)
        ]

    def sample(self, storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        rows, history_pad, action_pad = self.windows(storage)
        # the sampler's generator: `Sampler._rng`, which ReplayBuffer.set_rng sets (None: torch's)
        if self.start_weight == 1.0:
            pick = torch.randint(len(rows), (batch_size,), generator=self._rng)
        else:
            pick = torch.multinomial(
                self.weights(storage), batch_size, replacement=True, generator=self._rng
            )
        return rows[pick], {HISTORY_IS_PAD: history_pad[pick], ACTION_IS_PAD: action_pad[pick]}

    def _empty(self) -> None:
        self._table = self._table_key = self._weights = None

    def dumps(self, path):
        """Stateless: the windows follow from the storage."""

    def loads(self, path):
        """Stateless: the windows follow from the storage."""

    def state_dict(self) -> dict[str, Any]:
        return {
            "history": self.history,
            "chunk": self.chunk,
            "command_lag": self.command_lag,
            "anchor_last": self.anchor_last,
            "start_weight": self.start_weight,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        if (state_dict["history"], state_dict["chunk"]) != (self.history, self.chunk):
            raise ValueError(
                f"state_dict is for history {state_dict['history']}, chunk {state_dict['chunk']}; "
                f"this sampler has {self.history}, {self.chunk}"
            )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(history={self.history}, chunk={self.chunk}, "
            f"command_lag={self.command_lag}, anchor_last={self.anchor_last}, "
            f"start_weight={self.start_weight})"
        )


class KeyframeWindow(Transform):
    """``[B, n+1+m]`` (``"measured"``) or ``[B, n+1+2m]`` (``"command"``) window frames -> the
    ``[B]`` training sample.

    Out keys: ``("observation", key)`` ``[B, n+1, ...]`` for each observation key (oldest
    first, the anchor last), ``action`` ``[B, m, 8 * n_arms]`` (per arm: position, (w, x, y, z)
    quaternion, gripper: the env's keyframe action; commanded or measured, see the module's
    docstring) and ``target_joint_pos`` ``[B, m, n_joints]`` (for the kinematic loss). Image groups
    present in the frames (``rgb``, ``depth``, ``points``) are observations too: ``[B, n+1, ...]``,
    or with ``image_history=False`` the anchor's alone, ``[B, 1, ...]`` (the policy's vision
    encoder reads only the newest views).

    A replay-buffer transform only: it changes the batch shape, so it does not run in an env.
    """

    def __init__(
        self,
        history: int = 2,
        chunk: int = 2,
        observation_keys: tuple[str, ...] = DENSE_OBSERVATION_KEYS,
        pose_key: NestedKey = TCP_POSE,
        gripper_key: NestedKey = GRIPPER_COMMAND,
        joint_key: NestedKey = JOINT_POS,
        out_action_key: NestedKey = ACTION,
        out_joint_key: NestedKey = TARGET_JOINT_POS,
        action_source: str = "command",
        command_key: NestedKey = ACTION,
        image_history: bool = True,
        joint_target: str = "label",
        joint_command_key: NestedKey = JOINT_COMMAND,
    ):
        super().__init__(in_keys=[], out_keys=[])
        if joint_target not in JOINT_TARGETS:
            raise ValueError(f"joint_target must be one of {JOINT_TARGETS}, got {joint_target!r}")
        self.joint_target, self.joint_command_key = joint_target, joint_command_key
        self.image_history = bool(image_history)
        if history < 0 or chunk < 1:
            raise ValueError(f"history must be >= 0 and chunk >= 1, got {history}, {chunk}")
        self.history, self.chunk = int(history), int(chunk)
        self.observation_keys = tuple(observation_keys)
        self.pose_key, self.gripper_key, self.joint_key = pose_key, gripper_key, joint_key
        self.out_action_key, self.out_joint_key = out_action_key, out_joint_key
        if action_source not in ACTION_SOURCES:
            raise ValueError(
                f"action_source must be one of {ACTION_SOURCES}, got {action_source!r}"
            )
        self.action_source, self.command_key = action_source, command_key

    @property
    def window(self) -> int:
        extra = self.chunk if self.action_source == "command" else 0
        return self.history + 1 + self.chunk + extra

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        window = self.window
        if tensordict.ndim != 2 or tensordict.shape[1] != window:
            raise ValueError(
                f"KeyframeWindow(history={self.history}, chunk={self.chunk}, "
                f"action_source={self.action_source!r}) needs frames of shape [B, {window}], "
                f"got {list(tensordict.shape)}"
            )
        action_keys = (
            (self.command_key,)
            if self.action_source == "command"
            else (self.pose_key, self.gripper_key)
        )
        present = set(tensordict.keys(include_nested=True))
        if self.reads_joint_command and self.joint_command_key not in present:
            raise KeyError(
                f"window frames lack {self.joint_command_key!r}, the joints the controller's IK "
                "solved for each command (the kinematic target of commanded labels); the store "
                "predates it: collect it again (recipes/collect_demos.py) or train with "
                "joint_target='measured'"
            )
        for key in (*action_keys, self.joint_key, *self.observation_keys):
            if key not in present:
                raise KeyError(
                    f"window frames lack {key!r} (have {sorted(map(str, tensordict.keys()))})"
                )
        past = slice(0, self.history + 1)
        future = slice(self.history + 1, self.history + 1 + self.chunk)
        observation = TensorDict({}, batch_size=tensordict.shape[:1])
        for key in self.observation_keys:
            observation.set(key, tensordict.get(key)[:, past])
        anchor = slice(self.history, self.history + 1)
        for group in IMAGE_MODALITIES:
            if group in tensordict.keys():
                images = tensordict.get(group)[:, past if self.image_history else anchor]
                observation.set(group, images)
        commanded = slice(self.history + 1 + self.chunk, None)
        if self.action_source == "command":  # [B, m, 8 * arms], as sent
            action = tensordict.get(self.command_key)[:, commanded]
        else:
            pose = tensordict.get(self.pose_key)[:, future]  # [B, m, arms, 7]
            gripper = tensordict.get(self.gripper_key)[:, future].to(pose.dtype)  # [B, m, arms]
            action = torch.cat([pose, gripper.unsqueeze(-1)], dim=-1).flatten(-2)
        out = TensorDict(
            {
                OBSERVATION: observation,
                self.out_action_key: action,
                self.out_joint_key: tensordict.get(self.joint_command_key)[:, commanded]
                if self.reads_joint_command
                else tensordict.get(self.joint_key)[:, future],
            },
            batch_size=tensordict.shape[:1],
        )
        return out

    @property
    def reads_joint_command(self) -> bool:
        """Whether the joint targets come from the store's ``joint_command`` (commanded labels
        with ``joint_target="label"``)."""
        return self.action_source == "command" and self.joint_target == "label"

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError(
            "KeyframeWindow shapes replay-buffer samples; in an env, build history with CatFrames"
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(history={self.history}, chunk={self.chunk})"
