"""Text encoder: a frozen CLIP text model; features computed once per instruction (method §2).

`TextEncoder.load(name_or_path)` reads a hub name (through the local cache) or a local
directory holding a CLIP text model and its tokenizer. The pooled ([CLS]/EOS) feature is used;
it is computed once per instruction and cached, and the CLIP weights never train. Tests use a
tiny randomly initialised CLIP saved to a directory, through the same loading code.
"""

from __future__ import annotations

import os
import socket

import torch
from torch import nn

HUB_HOST, HUB_PORT, HUB_TIMEOUT = "huggingface.co", 443, 3.0  # s: one connection attempt


def hub_reachable() -> bool:
    """Whether the Hugging Face hub answers a TCP connection within ``HUB_TIMEOUT`` (never with
    ``HF_HUB_OFFLINE=1``)."""
    if os.environ.get("HF_HUB_OFFLINE", "0") not in ("", "0"):
        return False
    try:
        with socket.create_connection((HUB_HOST, HUB_PORT), timeout=HUB_TIMEOUT):
            return True
    except OSError:
        return False


class TextEncoder(nn.Module):
    def __init__(self, model, tokenizer):
        super().__init__()
        self.model = model.eval().requires_grad_(False)
        self.tokenizer = tokenizer
        self.out_dim = int(model.config.hidden_size)
        self._cache: dict[str, torch.Tensor] = {}

    @classmethod
    def load(cls, name_or_path: str) -> TextEncoder:
        from transformers import CLIPTextModel, CLIPTokenizer

        def read(local_only: bool):
            return (
                CLIPTokenizer.from_pretrained(name_or_path, local_files_only=local_only),
                CLIPTextModel.from_pretrained(name_or_path, local_files_only=local_only),
            )

        try:
            try:  # a local folder or the hub cache first: no network
                tokenizer, model = read(local_only=True)
            except OSError:
                if not hub_reachable():  # offline: fail now, not after minutes of retries
                    raise
                tokenizer, model = read(local_only=False)
        except OSError as error:
            raise FileNotFoundError(
                f"no CLIP text model at {name_or_path!r} (a local directory or a cached hub "
                f"name). Where the network is reachable, save one once with "
                f"`CLIPTextModel.from_pretrained(name).save_pretrained(folder)` and the same for "
                f"`CLIPTokenizer`, copy the folder here and point at it "
                f"(`KStarConfig.text_model=folder`, in the recipes `+model.text_model=folder`); "
                f"a checkpoint's own instructions need no text model; or switch language off "
                f"(use_language=False): {error}"
            ) from None
        return cls(model, tokenizer)

    @torch.no_grad()
    def encode(self, instructions: list[str]) -> torch.Tensor:
        """``[len(instructions), out_dim]`` pooled features (cached per instruction)."""
        todo = [s for s in dict.fromkeys(instructions) if s not in self._cache]
        if todo:
            tokens = self.tokenizer(
                todo,
                padding="max_length",
                truncation=True,
                max_length=self.tokenizer.model_max_length,
                return_tensors="pt",
            )
            pooled = self.model(**tokens).pooler_output
            self._cache.update(zip(todo, pooled, strict=True))
        return torch.stack([self._cache[s] for s in instructions])
