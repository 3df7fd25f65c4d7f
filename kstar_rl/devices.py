"""Device settings: ``auto``, ``cpu``, ``cuda`` or ``cuda:N``, and mixed precision.

``auto`` is the GPU when one is visible (under ``torchrun``, the rank's own: ``LOCAL_RANK``),
else the CPU. CPU is what the test suite runs on; a GPU is what users are expected to train on.
"""

from __future__ import annotations

import contextlib
import os

import torch

PRECISIONS = ("fp32", "bf16")


def resolve_device(spec: str | torch.device = "auto") -> torch.device:
    """The torch device a setting names; a GPU that is not there is a clear error."""
    if isinstance(spec, torch.device):
        return spec
    text = str(spec).strip().lower()
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if text == "auto":
        return (
            torch.device("cuda", local_rank) if torch.cuda.is_available() else torch.device("cpu")
        )
    if text == "cpu":
        return torch.device("cpu")
    if text == "cuda" or text.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise ValueError(f"device {spec!r} asked for, but torch sees no CUDA GPU here")
        index = local_rank if text == "cuda" else int(text.split(":", 1)[1])
        if index >= torch.cuda.device_count():
            raise ValueError(
                f"device {spec!r}: only {torch.cuda.device_count()} CUDA device(s) are visible"
            )
        return torch.device("cuda", index)
    raise ValueError(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {spec!r}")


def autocast(device: torch.device, precision: str = "fp32"):
    """Mixed-precision context for a forward pass: bf16 autocast, or nothing for fp32."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=torch.bfloat16)


@contextlib.contextmanager
def cpu_threads(count: int | None):
    """Run the block with ``count`` intra-op CPU threads (None: unchanged), then restore.

    A small batch's operations are too small to split: at batch 1 a 256-wide linear layer takes
    16 µs on one thread and 29 µs on two here (docs/performance.md). Switching costs < 1 µs.
    """
    previous = torch.get_num_threads()
    if count is None or count == previous:
        yield
        return
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
