"""Policies as artifacts: a folder with what sampling needs and nothing of training.

A training checkpoint (`kstar_rl.checkpoints`) holds the optimiser, the RNG streams and both
weight sets so that a run resumes exactly; it is not what one shares. A pretrained folder is::

    config.json               the policy's config (`to_dict`), the tasks trained on, the format
    model.safetensors         the weights (the EMA ones when exported from a checkpoint)
    statistics.json           the training statistics the normaliser was built from
    instructions.safetensors  the text feature of every instruction trained on (language on),
                              so that sampling needs no text model

`PretrainedPolicy` gives every policy network (`KStarDiffuser`, the baselines) its
``save_pretrained`` and ``from_pretrained``, as LeRobot's ``PreTrainedPolicy`` sits below its
policies; `kstar_rl.checkpoints.load_policy` reads a folder of any policy. safetensors holds
only tensors, so loading runs no code.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import ClassVar

from safetensors.torch import load_file, save_file

from kstar_rl.data.statistics import as_lists, as_tensors
from kstar_rl.devices import resolve_device

PRETRAINED_FORMAT = 1
CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
STATISTICS_FILE = "statistics.json"
INSTRUCTIONS_FILE = "instructions.safetensors"
HUB_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*/[A-Za-z0-9][A-Za-z0-9._-]*$")


class PretrainedPolicy:
    """Saving and loading a policy network as a pretrained folder. The network keeps
    ``config`` (with ``to_dict``), ``statistics`` and ``instruction_cache``, and is built as
    ``cls(config, statistics=..., instruction_cache=...)``; ``config_class`` names its config."""

    config_class: ClassVar[type]

    def save_pretrained(
        self, directory: str | Path, push_to_hub: str | None = None, tasks: list[str] | None = None
    ) -> Path:
        """Write this policy as a pretrained folder (the files above); ``tasks``: the tasks it
        was trained on, recorded so that evaluation knows where to run it. With
        ``push_to_hub`` (a repository id such as ``"lab/kstar-lift-ball"``) also upload the
        folder there (network access and a token: ``huggingface-cli login`` or ``HF_TOKEN``)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        config = {
            "format": PRETRAINED_FORMAT,
            "tasks": list(tasks or []),
            "model": self.config.to_dict(),
        }
        (directory / CONFIG_FILE).write_text(json.dumps(config, indent=1))
        # own CPU copies: safetensors stores neither shared nor strided views
        weights = {k: v.detach().cpu().contiguous().clone() for k, v in self.state_dict().items()}
        save_file(weights, str(directory / WEIGHTS_FILE), metadata={"format": "pt"})
        statistics = as_lists(self.statistics)
        (directory / STATISTICS_FILE).write_text(json.dumps(statistics, indent=1))
        cache = {k: v.detach().cpu().contiguous() for k, v in self.instruction_cache.items()}
        if cache:
            save_file(cache, str(directory / INSTRUCTIONS_FILE))
        if push_to_hub is not None:
            _push(directory, push_to_hub)
        return directory

    @classmethod
    def from_pretrained(cls, source: str | Path, device: str = "cpu"):
        """The policy of a pretrained folder, or of a Hub repository id when no such local
        folder exists, in eval mode on ``device``; a folder of another policy is refused."""
        directory = resolve_pretrained(source)
        config = pretrained_config(directory)
        model_config = cls.config_class.from_dict(config["model"], strict=True)
        statistics = as_tensors(json.loads((directory / STATISTICS_FILE).read_text()))
        instructions = (
            load_file(str(directory / INSTRUCTIONS_FILE))
            if (directory / INSTRUCTIONS_FILE).is_file()
            else {}
        )
        if getattr(model_config, "use_language", False) and not instructions:
            instructions = None  # no cached features: the text model is loaded from the config
        model = cls(model_config, statistics=statistics, instruction_cache=instructions)
        model.load_state_dict(load_file(str(directory / WEIGHTS_FILE)))  # strict: every key
        return model.to(resolve_device(device)).eval()


def pretrained_config(directory: str | Path) -> dict:
    """A pretrained folder's config.json (the format checked, every file present)."""
    directory = Path(directory)
    for name in (CONFIG_FILE, WEIGHTS_FILE, STATISTICS_FILE):
        if not (directory / name).is_file():
            raise FileNotFoundError(
                f"{directory} is not a pretrained policy folder: {name} is missing "
                f"(expected {CONFIG_FILE}, {WEIGHTS_FILE}, {STATISTICS_FILE})"
            )
    config = json.loads((directory / CONFIG_FILE).read_text())
    if config.get("format") != PRETRAINED_FORMAT:
        raise ValueError(
            f"{directory / CONFIG_FILE}: format {config.get('format')!r}, "
            f"expected {PRETRAINED_FORMAT}"
        )
    return config


def is_pretrained_folder(path: str | Path) -> bool:
    return Path(path, CONFIG_FILE).is_file() and Path(path, WEIGHTS_FILE).is_file()


def pretrained_tasks(directory: str | Path) -> list[str]:
    """The tasks a pretrained folder records its policy was trained on (may be empty)."""
    return list(json.loads(Path(directory, CONFIG_FILE).read_text()).get("tasks", []))


def resolve_pretrained(source: str | Path) -> Path:
    """A local folder as it is; otherwise a Hub repository id, downloaded (and cached) by
    huggingface_hub; anything else is refused by name."""
    path = Path(source)
    if path.is_dir():
        return path
    if HUB_ID.match(str(source)) and not path.exists():
        from huggingface_hub import snapshot_download

        return Path(snapshot_download(repo_id=str(source)))
    raise FileNotFoundError(
        f"no pretrained policy at {str(source)!r}: expected a folder holding {CONFIG_FILE} and "
        f"{WEIGHTS_FILE}, or a Hugging Face Hub repository id such as 'lab/kstar-lift-ball'"
    )


def _push(directory: Path, repo_id: str) -> None:
    from huggingface_hub import HfApi

    api = HfApi()
    api.create_repo(repo_id, exist_ok=True)
    api.upload_folder(folder_path=str(directory), repo_id=repo_id)
