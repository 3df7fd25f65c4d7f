"""`MinMaxNormalize`: dataset min-max statistics -> [-1, 1], invertible (Diffusion Policy's rule).

Statistics come from `ZarrStorage.statistics()` (per data key, per feature). Features whose
range is zero map to 0. ``min_span`` widens a narrower range around its middle: a feature the
demonstrations hold nearly still (aloha_handover_item_easy's idle right arm moves its joints
by under 0.008 rad) is otherwise magnified by 2 / span, and the millimetre a closed loop
strays from it reaches the network as +-50 or more. Forward normalises ``in_keys``; the
inverse maps ``in_keys_inv`` back (for actions written by a policy in normalised units).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import NestedKey
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.transforms import Transform

from kstar_rl.keys import OBSERVATION

RANGE_EPS = 1e-6


class MinMaxNormalize(Transform):
    """``x -> 2 (x - min) / (max - min) - 1`` per feature; inverse on ``in_keys_inv``.

    Args:
        bounds: key -> (min, max) tensors broadcastable to one frame of that key.
        in_keys: keys normalised on the way in (observations).
        in_keys_inv: keys de-normalised on the way out (actions); their bounds are in ``bounds``.
        min_span: a feature's range is widened to at least this around its middle (0: off);
            the widened bounds are the buffers, so a saved model keeps the ones it trained with.
    """

    def __init__(
        self,
        bounds: Mapping[NestedKey, tuple[torch.Tensor, torch.Tensor]],
        in_keys: Sequence[NestedKey] = (),
        in_keys_inv: Sequence[NestedKey] = (),
        min_span: float = 0.0,
    ):
        if not min_span >= 0:
            raise ValueError(f"min_span must be >= 0, got {min_span!r}")
        missing = [k for k in (*in_keys, *in_keys_inv) if k not in bounds]
        if missing:
            raise KeyError(f"no statistics for {missing}; have {list(bounds)}")
        super().__init__(
            in_keys=list(in_keys),
            out_keys=list(in_keys),
            in_keys_inv=list(in_keys_inv),
            out_keys_inv=list(in_keys_inv),
        )
        self._names = {}
        for k, (key, (low, high)) in enumerate(bounds.items()):
            low = torch.as_tensor(low, dtype=torch.float32)
            high = torch.as_tensor(high, dtype=torch.float32)
            if low.shape != high.shape or torch.any(high < low):
                raise ValueError(f"bounds of {key!r} must be min <= max of one shape")
            if min_span > 0:
                middle, half = (low + high) / 2, torch.clamp((high - low) / 2, min=min_span / 2)
                low, high = middle - half, middle + half
            self.register_buffer(f"low_{k}", low)
            self.register_buffer(f"high_{k}", high)
            self._names[key] = k

    @classmethod
    def from_statistics(
        cls,
        statistics: Mapping[str, Mapping[str, torch.Tensor]],
        keys: Sequence[str],
        prefix: NestedKey | None = OBSERVATION,
        inverse_keys: Sequence[str] = (),
        min_span: float = 0.0,
    ) -> MinMaxNormalize:
        """From `ZarrStorage.statistics()`: ``keys`` normalised under ``prefix``."""

        def nested(name: str) -> NestedKey:
            parts = tuple(name.split("/"))
            if prefix is None:
                return parts if len(parts) > 1 else parts[0]
            head = (prefix,) if isinstance(prefix, str) else tuple(prefix)
            return (*head, *parts)

        absent = [k for k in (*keys, *inverse_keys) if k not in statistics]
        if absent:
            raise KeyError(f"no statistics for {absent}; the store has {sorted(statistics)}")
        bounds = {nested(k): (statistics[k]["min"], statistics[k]["max"]) for k in keys}
        bounds.update({k: (statistics[k]["min"], statistics[k]["max"]) for k in inverse_keys})
        return cls(bounds, [nested(k) for k in keys], list(inverse_keys), min_span)

    def bounds(self, key: NestedKey) -> tuple[torch.Tensor, torch.Tensor]:
        k = self._names[key]
        return getattr(self, f"low_{k}"), getattr(self, f"high_{k}")

    def normalize(self, key: NestedKey, value: torch.Tensor) -> torch.Tensor:
        low, high = self.bounds(key)
        span = (high - low).to(value)
        scaled = 2 * (value - low.to(value)) / span.clamp(min=RANGE_EPS) - 1
        return torch.where(span > RANGE_EPS, scaled, torch.zeros_like(scaled))

    def denormalize(self, key: NestedKey, value: torch.Tensor) -> torch.Tensor:
        low, high = self.bounds(key)
        return (value + 1) / 2 * (high - low).to(value) + low.to(value)

    def _call(self, next_tensordict):
        for key in self.in_keys:
            if key in next_tensordict.keys(include_nested=True):
                next_tensordict.set(key, self.normalize(key, next_tensordict.get(key)))
        return next_tensordict

    forward = _call

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def _inv_call(self, tensordict):
        for key in self.in_keys_inv:
            if key in tensordict.keys(include_nested=True):
                tensordict.set(key, self.denormalize(key, tensordict.get(key)))
        return tensordict

    def normalized_spec(self, key: NestedKey, spec: TensorSpec) -> TensorSpec:
        """``spec`` as the normalised values fill it: a `Bounded` spec's bounds go through the
        same map (so data inside the env's bounds but outside the statistics is still inside);
        any other spec (unbounded, infinite bounds) keeps its shape and dtype as it is."""
        if not isinstance(spec, Bounded):
            return spec
        low, high = spec.space.low, spec.space.high
        if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
            return spec
        return Bounded(
            low=self.normalize(key, low),
            high=self.normalize(key, high),
            shape=spec.shape,
            dtype=spec.dtype,
            device=spec.device,
        )

    def _transform_keys(self, specs: Composite, keys: Sequence[NestedKey]) -> Composite:
        for key in keys:
            if key in specs.keys(include_nested=True, leaves_only=True):
                specs[key] = self.normalized_spec(key, specs[key])
        return specs

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        """Normalised observations: their bounds mapped (`normalized_spec`)."""
        return self._transform_keys(observation_spec, self.in_keys)

    def transform_action_spec(self, action_spec: Composite) -> Composite:
        """The action a policy writes is in normalised units (the inverse maps it back to the
        env's), so the spec seen from outside is the env's mapped forward."""
        return self._transform_keys(action_spec, self.in_keys_inv)

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        return self._transform_keys(state_spec, self.in_keys_inv)
