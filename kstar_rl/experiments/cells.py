"""One cell x seed: trained and evaluated, or its finished result reused (its own, or a twin's
of any suite with the same `run_identity`), refused where this run would train it otherwise."""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

from kstar_rl.experiments.evaluations import evaluation, reevaluate, with_keptback
from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.experiments.stores import check_same_store, demonstrations, store_provenance
from kstar_rl.experiments.suites import (
    SUITES,
    cell_folder,
    merged_model,
    run_identity,
    split_demos,
    split_policy,
)
from kstar_rl.training import TrainSettings, train

log = logging.getLogger(__name__)

# run settings outside a cell's identity that change its training; a finished cell trained with
# other values is refused rather than reused (defaults: cells recorded before the key existed)
TRAINING_KEYS = {
    "steps": None,
    "batch_size": None,
    "anchor_last": False,
    "joint_target": "measured",  # what cells trained before the setting existed used
    "start_weight": 1.0,
    "preset": "cpu",
    "model": {},
    "task_options": {},  # what the demonstrations and evaluations ran under (e.g. start_posture)
}


def check_trained_alike(settings: ReproduceSettings, result: dict, result_file: Path) -> None:
    """Refuse to reuse a finished cell that this run would have trained differently."""
    for key, default in TRAINING_KEYS.items():
        if key == "joint_target" and result.get("uses_kinematics") is False:
            continue  # a policy without the kinematic module reads no joint target
        recorded = result.get(key, default)
        wanted = getattr(settings, key)
        if recorded is not None and recorded != wanted:
            raise ValueError(
                f"{result_file} was trained with {key}={recorded}, but this run asks for "
                f"{key}={wanted}; use a fresh out_dir (or the same {key}) to keep cells apart"
            )


def finished_twin(settings: ReproduceSettings, identity: tuple, out: Path) -> Path | None:
    """The result file of a finished cell of any suite with the same identity."""
    task, seed = identity[:2]
    for suite, variants in SUITES.items():
        for variant, overrides in variants:
            twin = cell_folder(out, suite, variant, task, seed) / "result.json"
            if twin.exists() and run_identity(settings, task, overrides, seed) == identity:
                return twin
    return None


@dataclasses.dataclass(frozen=True)
class Cell:
    """One cell x seed: a suite's variant (its ``overrides``) on a task, trained from ``seed``."""

    suite: str
    variant: str
    task: str
    overrides: dict
    seed: int

    def folder(self, out: Path) -> Path:
        return cell_folder(out, self.suite, self.variant, self.task, self.seed)


def run_cell(
    settings: ReproduceSettings,
    suite: str,
    variant: str,
    task: str,
    overrides: dict,
    seed: int,
    out: Path,
) -> dict | None:
    """Train and evaluate one cell, or reuse its result: its own when it finished before, or
    a twin's (`finished_twin`, recorded as ``same_run_as``) since CPU training is
    deterministic. A finished cell evaluated on fewer than ``episodes`` is evaluated again
    (`reevaluate`), not retrained. None for an unfinished cell when ``finished_only``."""
    cell = Cell(suite, variant, task, overrides, seed)
    result = reused_result(settings, cell, out)
    if result is None:
        if settings.finished_only:
            return None
        result = trained_result(settings, cell, out)
    return with_keptback(settings, result, cell.folder(out), out)


def trained_result(settings: ReproduceSettings, cell: Cell, out: Path) -> dict:
    """Train one cell from its demonstrations and evaluate it (resuming a stopped training)."""
    folder = cell.folder(out)
    demos, overrides = split_demos(settings, cell.overrides)
    policy_name, overrides = split_policy(overrides)
    store = demonstrations(settings, cell.task, demos)
    log.info(
        "%s / %s / %s seed %d: training %d steps into %s",
        cell.suite,
        cell.variant,
        cell.task,
        cell.seed,
        settings.steps,
        folder,
    )
    train_settings = TrainSettings(
        store=str(store),
        preset=settings.preset,
        policy=policy_name,
        out_dir=str(folder),
        steps=settings.steps,
        batch_size=settings.batch_size,
        warmup_steps=settings.warmup_steps,
        seed=cell.seed,
        resume="latest",
        progress=settings.progress,
        eval_every=settings.eval_every,
        eval_episodes=settings.eval_episodes,
        eval_videos=settings.eval_videos,
        anchor_last=settings.anchor_last,
        joint_target=settings.joint_target,
        start_weight=settings.start_weight,
        model=merged_model(settings, overrides, policy_name),
    )
    trained = train(train_settings)
    result = {
        **evaluation(settings, cell.task, Path(trained["checkpoint"]), folder),
        "suite": cell.suite,
        "variant": cell.variant,
        "seed": cell.seed,
        "demos": demos,
        **{key: getattr(settings, key) for key in TRAINING_KEYS},
        "uses_kinematics": bool(train_settings.model_config("panda", 1).use_kinematics),
        "evaluations": trained["evaluations"],
        **store_provenance(store),
    }
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def reused_result(settings: ReproduceSettings, cell: Cell, out: Path) -> dict | None:
    """The cell's own finished result, or its deterministic twin's copied under its name; a
    result on fewer than ``episodes`` is evaluated again; None when the cell must train."""
    folder = cell.folder(out)
    result_file = folder / "result.json"
    if result_file.exists():
        result = json.loads(result_file.read_text())
        check_trained_alike(settings, result, result_file)
        check_same_store(settings, result, result_file)
        if result["episodes"] >= settings.episodes:
            return result
        if not result.get("same_run_as"):
            return reevaluate(settings, folder, result)
    identity = run_identity(settings, cell.task, cell.overrides, cell.seed)
    twin = finished_twin(settings, identity, out)
    if twin is None:
        return None
    origin = json.loads(twin.read_text()).get("same_run_as") or str(twin.parent.relative_to(out))
    trained = out / origin  # the cell that trained: its result is never behind a copy's
    result = json.loads((trained / "result.json").read_text())
    check_trained_alike(settings, result, trained / "result.json")
    check_same_store(settings, result, trained / "result.json")
    if result["episodes"] < settings.episodes:
        result = reevaluate(settings, trained, result)
    result.update(suite=cell.suite, variant=cell.variant, same_run_as=origin)
    folder.mkdir(parents=True, exist_ok=True)
    result_file.write_text(json.dumps(result, indent=1))
    return result
