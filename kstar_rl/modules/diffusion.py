"""DDPM training noise and DDPM/DDIM sampling with diffusers' schedulers (method §5).

Training uses DDPM's forward process with ``train_steps`` (100) steps; the denoiser predicts
the noise (``prediction_type="epsilon"``, Diffusion Policy's choice) or the clean chunk
(``"sample"``); sampling runs either scheduler with any number of inference steps
(1 ... train_steps) on the same noise schedule. Samples are clipped to [-1, 1], the range of
the action representation.

DDIM's deterministic update runs on `DDIMUpdate`: diffusers' own formula over coefficients read
from its scheduler once per step count, because `DDIMScheduler.step` spends ~0.3 ms of Python
bookkeeping per call, half of a CPU denoising step (docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler, DDPMScheduler
from diffusers.utils.torch_utils import randn_tensor

SCHEDULERS = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler}


class DDIMUpdate:
    """Deterministic (eta = 0) DDIM steps of a set-up `DDIMScheduler`, its arithmetic in its
    order on the same float32 coefficients, so the result is the scheduler's to the bit
    (tests/modules/test_diffusion_sampling.py)."""

    def __init__(self, scheduler: DDIMScheduler):
        config = scheduler.config
        if config.thresholding or config.prediction_type not in ("epsilon", "sample"):
            raise ValueError(
                "DDIMUpdate covers clipping and the epsilon / sample predictions, got "
                f"thresholding={config.thresholding}, prediction_type={config.prediction_type!r}"
            )
        self.prediction_type = config.prediction_type
        self.clip = config.clip_sample_range if config.clip_sample else None
        gap = config.num_train_timesteps // scheduler.num_inference_steps
        self.coefficients = []
        for t in scheduler.timesteps.tolist():
            alpha = scheduler.alphas_cumprod[t]
            previous = t - gap
            cumulative = scheduler.alphas_cumprod
            alpha_prev = cumulative[previous] if previous >= 0 else scheduler.final_alpha_cumprod
            beta = 1 - alpha
            direction = (1 - alpha_prev - 0.0) ** (0.5)  # eta = 0: no variance term
            roots = (alpha ** (0.5), beta ** (0.5), alpha_prev ** (0.5))
            self.coefficients.append((*roots, direction))

    def __call__(self, output: torch.Tensor, k: int, sample: torch.Tensor) -> torch.Tensor:
        """The sample before the k-th timestep's from the model's ``output`` at it."""
        return ddim_arithmetic(
            output, sample, self.coefficients[k], self.prediction_type == "epsilon", self.clip
        )

    def table(self, device: torch.device | str = "cpu") -> torch.Tensor:
        """``[S, 4]`` the coefficients as one tensor, `ddim_chain`'s (built once per
        device)."""
        tables = self.__dict__.setdefault("_tables", {})
        key = str(device)
        if key not in tables:
            tables[key] = torch.stack([torch.stack(c) for c in self.coefficients]).to(device)
        return tables[key]


def ddim_arithmetic(output, sample, coefficients, epsilon: bool, clip: float | None):
    """diffusers' deterministic DDIM update, in its order, on (sqrt alpha_t, sqrt(1 - alpha_t),
    sqrt alpha_prev, direction) given as scalars or 0-d tensors."""
    root_alpha, root_beta, root_alpha_prev, direction = coefficients
    if epsilon:
        original = (sample - root_beta * output) / root_alpha
        noise = output
    else:
        original = output
        noise = (sample - root_alpha * original) / root_beta
    if clip is not None:
        original = original.clamp(-clip, clip)
    return root_alpha_prev * original + direction * noise


def ddim_chain(denoise, x: torch.Tensor, table: torch.Tensor, epsilon: bool, clip):
    """The deterministic DDIM chain from the noise ``x`` on `DDIMUpdate.table`'s coefficients
    ``[S, 4]``, ``denoise(x, k)`` the k-th step's prediction, clipped to [-1, 1]: tensors and
    Python alone, so `torch.compile` traces it whole (`compiled_keyframes`)."""
    for k in range(table.shape[0]):
        x = ddim_arithmetic(denoise(x, k), x, table[k].unbind(-1), epsilon, clip)
    return x.clamp(-1, 1)


class ChunkDiffusion:
    def __init__(
        self,
        train_steps: int = 100,
        beta_schedule: str = "squaredcos_cap_v2",
        prediction_type: str = "epsilon",
    ):
        self.train_steps = train_steps
        self.prediction_type = prediction_type
        # every scheduler is built from these settings, not by `from_config`, which imports
        # each scheduler diffusers lists as compatible (scipy.stats among them: about a second)
        self.settings = dict(
            num_train_timesteps=train_steps,
            beta_schedule=beta_schedule,
            clip_sample=True,
            prediction_type=prediction_type,
            # "trailing": a single inference step starts from t = T - 1, not from t = 0
            timestep_spacing="trailing",
        )
        self.scheduler = DDPMScheduler(**self.settings)
        self._samplers: dict[tuple[str, int], object] = {}
        self._ddim_updates: dict[int, DDIMUpdate] = {}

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
            scheduler = SCHEDULERS[kind](**self.settings)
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
        if kind == "ddim":
            update = self.ddim_update(steps)
            for k in range(len(scheduler.timesteps)):
                x = update(denoise(x, k), k, x)
        else:
            for k, t in enumerate(scheduler.timesteps):
                output = denoise(x, k)
                x = scheduler.step(output, t, x, generator=generator).prev_sample
        return x.clamp(-1, 1)

    def ddim_update(self, steps: int) -> DDIMUpdate:
        if steps not in self._ddim_updates:
            self._ddim_updates[steps] = DDIMUpdate(self.sampler("ddim", steps))
        return self._ddim_updates[steps]

    def timesteps(self, kind: str, steps: int) -> torch.Tensor:
        return self.sampler(kind, steps).timesteps
