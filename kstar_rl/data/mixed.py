"""`MixedReplayBuffer`: one batch of keyframe windows drawn from several stores at once.

Multi-task training reads one store per task. Each sample of a batch picks its store with
probability proportional to the store's number of windows (so the batch is uniform over all
windows of all stores, as if they were one dataset), then the store's own replay buffer
(`keyframe_replay_buffer`, with that store's transforms, e.g. its instruction's features)
draws the window. Rows come back concatenated, with ``task_index`` saying which store each
came from.

TorchRL's `ReplayBufferEnsemble` is not used: it stacks a leading buffer dimension and draws
the same count from a fixed number of buffers per batch, where training wants one flat batch
mixed by dataset size.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import TensorDictReplayBuffer

TASK_INDEX = "task_index"


class MixedReplayBuffer:
    """Args:
    buffers: one keyframe replay buffer per store (each with a `KeyframeWindowSampler`).
    batch_size: windows per ``sample()``.
    keys: the keys kept from every buffer's sample (the stores must agree on them; others,
        such as cameras only one store recorded, are dropped).
    """

    def __init__(
        self,
        buffers: Sequence[TensorDictReplayBuffer],
        batch_size: int,
        keys: Sequence | None = None,
    ):
        if not buffers:
            raise ValueError("MixedReplayBuffer needs at least one replay buffer")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.buffers = list(buffers)
        self.batch_size = int(batch_size)
        self.keys = None if keys is None else list(keys)
        counts = [len(b.sampler.windows(b.storage)[0]) for b in self.buffers]
        self.window_counts = torch.tensor(counts, dtype=torch.float64)

    @property
    def weights(self) -> torch.Tensor:
        """Each store's share of a batch (its windows over all windows)."""
        return self.window_counts / self.window_counts.sum()

    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        n = batch_size or self.batch_size
        if len(self.buffers) == 1:  # no draw of stores: one store samples as it always did
            only = self.buffers[0].sample(n)
            only.set(TASK_INDEX, torch.zeros(n, dtype=torch.long))
            return self._select(only)
        picks = torch.multinomial(self.weights, n, replacement=True)
        parts = []
        for index, buffer in enumerate(self.buffers):
            count = int((picks == index).sum())
            if count:
                part = self._select(buffer.sample(count))
                part.set(TASK_INDEX, torch.full((count,), index, dtype=torch.long))
                parts.append(part)
        return torch.cat(parts)

    def _select(self, batch: TensorDictBase) -> TensorDictBase:
        if self.keys is None:
            return batch
        present = [k for k in self.keys if k in batch.keys(include_nested=True)]
        return batch.select(*present, TASK_INDEX, strict=False)

    def episodes(self) -> list[list[int]]:
        """Per store, the episodes its sampler draws from (its shard)."""
        return [list(b.sampler.episodes(b.storage)) for b in self.buffers]
