"""`InstructionFeatures`: the task instruction's text feature as an observation entry.

The same transform serves an env (every reset and step gets ``("observation",
"text_features")``) and a replay buffer (every sample of a task's store gets it), so training
batches and evaluation steps condition on the instruction the same way. The feature is computed
once per instruction by the policy's frozen text encoder (`KStarDiffuser.instruction_feature`)
and handed over as a tensor: the transform itself needs no text model.
"""

from __future__ import annotations

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from kstar_rl import keys

TEXT_FEATURES_KEY = (keys.OBSERVATION, keys.TEXT_FEATURES)  # its nested key


class InstructionFeatures(Transform):
    """Writes a fixed ``[D]`` feature (broadcast over the batch) to ``out_key``.

    Args:
        features: ``[D]`` the instruction's feature.
        out_key: where it goes (default ``("observation", "text_features")``).
    """

    def __init__(self, features: torch.Tensor, out_key: NestedKey = TEXT_FEATURES_KEY):
        super().__init__(in_keys=[], out_keys=[out_key])
        features = torch.as_tensor(features, dtype=torch.float32)
        if features.ndim != 1 or not torch.isfinite(features).all():
            raise ValueError(
                f"features must be a finite [D] vector, got shape {tuple(features.shape)}"
            )
        self.register_buffer("features", features)

    def _write(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict.batch_size, self.features.shape[0])
        device = tensordict.device or self.features.device
        tensordict.set(self.out_keys[0], self.features.to(device).expand(shape).clone())
        return tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase):
        return self._write(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._write(tensordict)

    def transform_observation_spec(self, observation_spec):
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=(*observation_spec.shape, self.features.shape[0]),
            dtype=torch.float32,
            device=observation_spec.device,
        )
        return observation_spec
