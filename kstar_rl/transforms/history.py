"""`KeyframeHistory`: the last ``history + 1`` keyframe observations, stacked, in an env.

One env step is one keyframe, so TorchRL's `CatFrames` over env steps is a history over
keyframes. Each key gets a new time dim just left of its frame dims (``[..., T, *frame]``,
oldest first, the newest last), padded at reset by repeating the first observation, the
layout `kstar_rl.data.KeyframeWindow` gives replay samples.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping

from tensordict import NestedKey
from torchrl.envs.transforms import CatFrames, Compose, UnsqueezeTransform


class KeyframeHistory(Compose):
    """Stack the current and ``history`` previous observations of each key.

    Args:
        history: previous keyframes kept (n); 0 gives ``T = 1``.
        frame_ranks: key -> number of dims of one frame (``("observation", "joint_pos")``: 1,
            ``("observation", "tcp_pose")``: 2). `frame_ranks_from_spec` reads them from an env.
    """

    def __init__(self, history: int, frame_ranks: Mapping[NestedKey, int]):
        if history < 0:
            raise ValueError(f"history must be >= 0, got {history}")
        if not frame_ranks:
            raise ValueError("KeyframeHistory needs at least one key")
        groups: dict[int, list] = defaultdict(list)
        for key, rank in frame_ranks.items():
            groups[int(rank)].append(key)
        transforms = []
        for rank, keys in sorted(groups.items()):
            dim = -(rank + 1)
            transforms.append(UnsqueezeTransform(dim=dim, in_keys=keys, out_keys=keys))
            if history:
                transforms.append(
                    CatFrames(N=history + 1, dim=dim, in_keys=keys, out_keys=keys, padding="same")
                )
        super().__init__(*transforms)
        self.history = history
        self.frame_ranks = dict(frame_ranks)


def frame_ranks_from_spec(observation_spec, keys) -> dict[NestedKey, int]:
    """key -> frame rank, from an env's (unbatched) observation spec."""
    batch = len(observation_spec.shape)
    return {key: len(observation_spec[key].shape) - batch for key in keys}
