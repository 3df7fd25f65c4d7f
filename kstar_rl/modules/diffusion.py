"""DDPM training noise and DDPM/DDIM sampling with diffusers' schedulers (method §5).

Training uses DDPM's forward process with ``train_steps`` (100) steps; the denoiser predicts
the noise (``prediction_type="epsilon"``, Diffusion Policy's choice) or the clean chunk
(``"sample"``); sampling runs either scheduler with any number of inference steps
(1 ... train_steps) on the same noise schedule. Samples are clipped to [-1, 1], the range of
the action representation.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from diffusers.utils.torch_utils import randn_tensor

SCHEDULERS = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler}


class ChunkDiffusion:
    def __init__(
        self,
        train_steps: int = 100,
        beta_schedule: str = "squaredcos_cap_v2",
        prediction_type: str = "epsilon",
    ):
        self.train_steps = train_steps
        self.prediction_type = prediction_type
        self.scheduler = DDPMScheduler(
            num_train_timesteps=train_steps,
            beta_schedule=beta_schedule,
            clip_sample=True,
            prediction_type=prediction_type,
            # "trailing": a single inference step starts from t = T - 1, not from t = 0
            timestep_spacing="trailing",
        )
        self._samplers: dict[tuple[str, int], object] = {}

    def add_noise(self, clean: torch.Tensor, generator: torch.Generator | None = None):
        """-> (noisy, noise, step) with one uniformly drawn step per sample."""
        noise = torch.randn(
            clean.shape, generator=generator, device=clean.device, dtype=clean.dtype
        )
        step = torch.randint(
            0, self.train_steps, (clean.shape[0],), generator=generator, device=clean.device
        )
        return self.scheduler.add_noise(clean, noise, step), noise, step

    def target(self, clean: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """What the denoiser is trained to output for this noised sample."""
        return noise if self.prediction_type == "epsilon" else clean

    def sampler(self, kind: str, steps: int):
        key = (kind, steps)
        if key not in self._samplers:
            if kind not in SCHEDULERS:
                raise ValueError(f"sampler must be one of {sorted(SCHEDULERS)}, got {kind!r}")
            if not 1 <= steps <= self.train_steps:
                raise ValueError(f"inference steps must be in [1, {self.train_steps}], got {steps}")
            scheduler = SCHEDULERS[kind].from_config(self.scheduler.config)
            scheduler.set_timesteps(steps)
            self._samplers[key] = scheduler
        return self._samplers[key]

    @torch.inference_mode()
    def sample(
        self,
        denoise: Callable[[torch.Tensor, int], torch.Tensor],
        shape: tuple[int, ...],
        kind: str,
        steps: int,
        generator: torch.Generator | list[torch.Generator] | None = None,
        device: torch.device | str = "cpu",
    ) -> torch.Tensor:
        """Run the reverse chain; ``denoise(x, k)`` predicts the noise (or the clean chunk) at
        the k-th timestep of ``self.timesteps(kind, steps)``. ``generator`` may be one per row
        (diffusers' convention): each row's noise is then independent of the others'."""
        scheduler = self.sampler(kind, steps)
        x = randn_tensor(shape, generator=generator, device=torch.device(device))
        for k, t in enumerate(scheduler.timesteps):
            output = denoise(x, k)
            if kind == "ddim":
                x = scheduler.step(output, t, x, eta=0.0).prev_sample
            else:
                x = scheduler.step(output, t, x, generator=generator).prev_sample
        return x.clamp(-1, 1)

    def timesteps(self, kind: str, steps: int) -> torch.Tensor:
        return self.sampler(kind, steps).timesteps
