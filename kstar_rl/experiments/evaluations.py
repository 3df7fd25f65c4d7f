"""A cell's evaluations: the first one on ``episodes`` seeded episodes, the same again on more
episodes (`reevaluate`), and the one on the kept-back seeds (``keptback_seed``)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from kstar_rl.checkpoints import load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.evaluation import EVAL_SEED_OFFSET, EvaluationReport, evaluate
from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.experiments.stores import store_path, task_options

log = logging.getLogger(__name__)


def evaluation(
    settings: ReproduceSettings,
    task: str,
    checkpoint: Path,
    folder: Path,
    first_seed: int = EVAL_SEED_OFFSET,
) -> dict:
    """The summary of a checkpoint on ``settings.episodes`` seeded episodes from ``first_seed``,
    with each episode's outcome (for the bootstrap interval of the gap between policies)."""
    report = evaluate(
        load_policy(checkpoint),
        task,
        settings.episodes,
        first_seed=first_seed,
        video_episodes=0,
        out_dir=folder,
        workers=settings.workers,
        task_options=task_options(settings),
    )
    return summarised(report)


def summarised(report: EvaluationReport) -> dict:
    return {**report.summary(), "outcomes": [e.success for e in report.episodes]}


def reevaluate(settings: ReproduceSettings, folder: Path, result: dict) -> dict:
    """A finished cell evaluated on more episodes than before, without retraining; the seeds
    run from the same first seed, so the earlier episodes are the first of the new ones."""
    earlier = {k: result[k] for k in ("episodes", "success_rate", "success_ci95")}
    result = {**result, **evaluation(settings, result["task"], folder / "final.pt", folder)}
    result["earlier_evaluations"] = [*result.get("earlier_evaluations", []), earlier]
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def check_keptback_seeds(settings: ReproduceSettings) -> None:
    """The kept-back seeds must not be the first evaluation's (checked before anything runs)."""
    first, episodes = settings.keptback_seed, settings.episodes
    if (
        first is not None
        and first < EVAL_SEED_OFFSET + episodes
        and (EVAL_SEED_OFFSET < first + episodes)
    ):
        raise ValueError(
            f"keptback_seed={first} overlaps the first evaluation's seeds {EVAL_SEED_OFFSET}.."
            f"{EVAL_SEED_OFFSET + episodes - 1}; expected a first seed at or above "
            f"{EVAL_SEED_OFFSET + episodes} or at most {EVAL_SEED_OFFSET - episodes}"
        )


def with_keptback(settings: ReproduceSettings, result: dict, folder: Path, out: Path) -> dict:
    """The cell's result with its evaluation on the kept-back seeds (``keptback_seed``), added
    and saved when the run asks for one and the result lacks it (one on more episodes from the
    same seed is kept, as the first evaluation is)."""
    first = settings.keptback_seed
    if first is None:
        return result
    recorded = result.get("keptback") or {}
    if recorded.get("first_seed") == first and recorded.get("episodes", 0) >= settings.episodes:
        return result
    origin = result.get("same_run_as")
    trained = out / origin if origin else folder  # a twin's checkpoint is its origin's
    store = store_path(settings, result["task"], result["demos"])
    result = {**result, "keptback": keptback_evaluation(settings, result["task"], trained, store)}
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def keptback_evaluation(settings: ReproduceSettings, task: str, trained: Path, store: Path) -> dict:
    """A checkpoint's summary on ``episodes`` seeds from ``keptback_seed``, seeds no
    demonstration and no first evaluation used: the numbers to report when the first
    evaluation's seeds have been looked at while choosing. Kept in
    ``<cell>/keptback/<task>_evaluation.json`` (what `recipes/evaluate.py` writes there with
    ``out_dir=<cell>/keptback``); a file already there that starts with those seeds is read
    back, one with other seeds is refused rather than overwritten."""
    first, episodes = settings.keptback_seed, settings.episodes
    wanted = list(range(first, first + episodes))
    if store.exists():
        demonstrated = sorted(set(wanted) & set(ZarrStorage(str(store)).episode_seeds.tolist()))
        if demonstrated:
            raise ValueError(
                f"keptback_seed={first}: seeds {demonstrated[:5]} are demonstrations in {store}; "
                "expected seeds no demonstration used"
            )
    path = trained / "keptback" / f"{task}_evaluation.json"
    report = EvaluationReport.read_json(path) if path.exists() else None
    if report is not None:
        seeds = [e.seed for e in report.episodes]
        if seeds[:episodes] == wanted:
            report.episodes = report.episodes[:episodes]
        elif seeds and seeds == wanted[: len(seeds)]:
            report = None  # fewer of the same seeds: evaluated again on all of them
        else:
            held = f"seeds {seeds[0]}..{seeds[-1]}" if seeds else "no episode"
            raise ValueError(
                f"{path} holds {held}, but this run asks for seeds {first}..{wanted[-1]}; "
                "move it, or ask for the keptback_seed it was evaluated from"
            )
    if report is None:
        log.info(
            "%s: evaluating %s on the kept-back seeds %d..%d", task, trained, first, wanted[-1]
        )
        return {
            **evaluation(settings, task, trained / "final.pt", trained / "keptback", first),
            "first_seed": first,
        }
    return {**summarised(report), "first_seed": first}
