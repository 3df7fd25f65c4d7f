"""`EpisodeWriter`: the replay-buffer writer of a demonstration store.

TorchRL's round-robin writer keeps its own cursor and would overwrite a reopened store from
row 0; a demonstration store only grows by whole episodes, so ``ReplayBuffer.extend(episode)``
appends one episode at the storage's end whatever the buffer's history.
"""

from __future__ import annotations

from typing import Any

import torch
from torchrl.data.replay_buffers.writers import Writer


class EpisodeWriter(Writer):
    """``extend(frames)`` appends ``frames`` (``[T]``) as one episode of a `ZarrStorage`."""

    def add(self, data: Any) -> int:
        raise RuntimeError(
            "a demonstration store grows by whole episodes: use extend() with the [T] frames"
        )

    def extend(self, data: Any) -> torch.Tensor:
        start = len(self._storage)
        self._storage.append_episode(data)
        return torch.arange(start, len(self._storage))

    def _empty(self, empty_write_count: bool = True) -> None:
        """Nothing to reset: the position is always the storage's end."""

    def dumps(self, path):
        """Stateless."""

    def loads(self, path):
        """Stateless."""

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        return None
