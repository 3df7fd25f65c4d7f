"""A cell's demonstration store: where it lives, its collection, and the provenance checks
that keep a cell from training (or being reused) on demonstrations other than its own."""

from __future__ import annotations

import logging
from pathlib import Path

from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import COLLECTED_BY, CollectionConfig, collect
from kstar_rl.data.fingerprint import store_fingerprint
from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.provenance import UNKNOWN, code_commit
from kstar_rl.training.settings import preset_config

log = logging.getLogger(__name__)


def observed(settings: ReproduceSettings):
    """What the run's policies observe: the preset's observation under the ``model`` overrides."""
    return preset_config(settings.preset, settings.model).observation


def task_options(settings: ReproduceSettings) -> dict:
    """The run's task options (e.g. ``start_posture``: `kstar_rl.envs.arm_variation`), for the
    demonstrations, the training-time and the final evaluations alike."""
    return dict(sorted((settings.task_options or {}).items()))


def store_path(settings: ReproduceSettings, task: str, demos: int) -> Path:
    """Where a cell's demonstrations live: one store per task, count and preset, per zoom
    (the run's ``model`` overrides can zoom a camera, which changes what is recorded) and per
    task option (``task_options``: another scene distribution)."""
    observation = observed(settings)
    suffix = "" if settings.preset == "cpu" else f"_{settings.preset}"
    suffix += "".join(f"_zoom-{camera}{factor:g}" for camera, factor in observation.zoom)
    suffix += "".join(f"_{name}{value:g}" for name, value in task_options(settings).items())
    return Path(settings.data_dir) / f"{task}_{demos}{suffix}.zarr"


def demonstrations(settings: ReproduceSettings, task: str, demos: int) -> Path:
    """The cell's store (`store_path`), collected (or completed) with what the preset's
    policies observe; cells of one task and preset share it."""
    observation = observed(settings)
    store = store_path(settings, task, demos)
    store.parent.mkdir(parents=True, exist_ok=True)
    log.info("%s: %d demonstrations in %s", task, demos, store)
    config = CollectionConfig.for_policy(
        task, demos, observation, workers=settings.workers, task_options=task_options(settings)
    )
    collect(str(store), config)
    check_store_code(settings, store)
    return store


def check_store_code(settings: ReproduceSettings, store: Path) -> None:
    """Refuse a store found by name that other code wrote (its ``collected_by`` commits):
    a cell trained on it would not be what this code's demonstrations give."""
    commits = ZarrStorage(store).attributes.get(COLLECTED_BY, [UNKNOWN])
    others = [c for c in commits if c != code_commit()]
    if others and not settings.store_from_other_code:
        raise ValueError(
            f"{store} holds demonstrations written by other code ({', '.join(others)}; this is "
            f"{code_commit()}): delete it to re-collect, or pass store_from_other_code=true to "
            "train on it anyway (each cell records the store's commits and fingerprint)"
        )


def store_provenance(store: Path) -> dict:
    """What a cell records of the code and the demonstrations behind it."""
    return {
        "commit": code_commit(),
        "store_fingerprint": store_fingerprint(store),
        "store_collected_by": ZarrStorage(store).attributes.get(COLLECTED_BY, [UNKNOWN]),
    }


def check_same_store(settings: ReproduceSettings, result: dict, result_file: Path) -> None:
    """Refuse to reuse a finished cell whose demonstrations were not the store now there."""
    recorded = result.get("store_fingerprint")
    store = store_path(settings, result["task"], result["demos"])
    if recorded is None or not store.exists():
        return
    if store_fingerprint(store) != recorded:
        raise ValueError(
            f"{result_file} was trained on demonstrations with fingerprint {recorded[:12]}, "
            f"but {store} now holds {store_fingerprint(store)[:12]}: use a fresh out_dir, or "
            "delete the cell to train it again"
        )
