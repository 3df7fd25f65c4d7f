"""The paper's experiments at CPU scale: train and evaluate every cell, then tabulate and plot.

    python recipes/reproduce.py                   # suite=main: KStar vs DP-EE and Diffusion Policy
    python recipes/reproduce.py suite=history tasks=[lift_ball] seeds=[0,1,2]
    python recipes/reproduce.py variants=[dp_ee] seeds=[0,1,2]            # one policy only
    python recipes/reproduce.py suite=all steps=20000 episodes=100
    python recipes/reproduce.py preset=image_cpu batch_size=32 steps=6000 out_dir=outputs/img

Suites (recipes/config/reproduce.yaml): ``main`` (KStar, DP-EE and Diffusion Policy ``dp`` per
task), ``state`` (KStar with the robot state through the graph alone), ``demos``
(20/50/100), ``chunk`` (1/2/5), ``history`` (0/1/2), ``lambda`` (0.1/0.5/0.9), ``components``
(full / without graph / without kinematics / without both), ``all``. Each cell x seed trains
with `kstar_rl.training.train` (periodic evaluation on, for the success-vs-step curve) and is
evaluated on ``episodes`` seeded episodes (from seed 100000); with ``keptback_seed`` set, also
on as many from that seed, into ``<cell>/keptback`` (the numbers to report when the first
seeds were looked at while choosing settings). Finished cells are kept: a rerun resumes where it
stopped, and a rerun with more ``episodes`` evaluates finished cells again without retraining.
Progress goes to the console and ``<out_dir>/reproduce.log``, a line at a time. With
``finished_only=true`` nothing trains: the table holds the finished cells and lists the others
as not run.
Writes ``<out>/results_<suite>.json``, ``<out>/results_<suite>.md`` (our table beside the
paper's numbers, docs/method.md §6, KStar's mean gap over DP-EE with a bootstrap interval, and one
row per cell) and PNG plots, named after the suite, so that suites run one after another into
one out_dir (they share cells: `finished_twin`) keep each other's tables.

Each cell records the commit it was trained at and its store's content fingerprint
(`kstar_rl.data.fingerprint`), both in the cells table. A store found by name that other code
collected (its ``collected_by`` commits) is refused unless ``store_from_other_code=true``; a
finished cell whose store now holds other demonstrations is refused as well.

``preset`` picks the setting (`kstar_rl.training.PRESETS`): ``cpu`` (low-dim with object poses)
or ``image_cpu`` (two 64 px RGB-D cameras, no object poses). Demonstrations are collected as
the preset's policy observes them, into ``<data_dir>/<task>_<demos>[_<preset>].zarr``; an
out_dir holds one preset (a cell trained with another is refused). DP-EE in ``main`` is the
KStar without its joint structure (`KStarConfig.dp_ee`: no joint angles at all); ``dp`` is
Diffusion Policy itself (`kstar_rl.modules.baselines`, its own encoder and U-Net), the paper's
DP-EE as its authors built it, which never shares a cell with KStar's; the components suite's
"no graph, no kinematics" is KStar's network with those parts off
(`without_graph_and_kinematics`); in image mode, which reads no joint angle as state, that is
``dp_ee`` and reuses its cell.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from omegaconf import DictConfig, ListConfig, OmegaConf

from kstar_rl.checkpoints import load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import COLLECTED_BY, CollectionConfig, collect
from kstar_rl.data.fingerprint import store_fingerprint
from kstar_rl.envs.experts import EXPERTS
from kstar_rl.evaluation import EVAL_SEED_OFFSET, EvaluationReport, evaluate, mean_gap_interval
from kstar_rl.modules.policies import POLICIES
from kstar_rl.provenance import UNKNOWN, code_commit
from kstar_rl.recipe_settings import (
    COUNT,
    FLAG,
    IMPORTS,
    Setting,
    check_settings,
    exits_on_bad_settings,
)
from kstar_rl.training import PRESETS, TrainSettings, train
from kstar_rl.training.settings import preset_config

# Hydra sends it to the console and to <out_dir>/reproduce.log, a line at a time
log = logging.getLogger("reproduce")

# docs/method.md §6: RLBench2 success %, 100 demos unless noted (mean over the five Panda tasks for
# the ablations, per task for the main table)
PAPER_MAIN = {
    "kstar": {
        "push_box": 83.0,
        "lift_ball": 98.7,
        "handover_item_easy": 27.0,
        "pick_laptop": 43.7,
        "sweep_dustpan": 89.0,
    },
    "dp_ee": {
        "push_box": 61.0,
        "lift_ball": 59.7,
        "handover_item_easy": 2.0,
        "pick_laptop": 10.3,
        "sweep_dustpan": 69.7,
    },
}
PAPER_ABLATIONS = {
    "demos": {"20": 58.0, "50": 62.5, "100": 68.2},
    "chunk": {"1": 48.5, "2": 68.2, "5": 58.9},
    "history": {"0": 39.1, "1": 51.1, "2": 68.2},
    "lambda": {"0.1": 61.1, "0.5": 63.1, "0.9": 68.2},
    "components": {"full": 23.4, "no kinematics": 16.8, "no graph, no kinematics": 14.8},
}
SUITES = {
    # the paper's DP-EE: no graph, no kinematic module, no joint angles (KStarConfig.dp_ee)
    "main": [
        ("kstar", {}),
        ("dp_ee", {"use_graph": False, "use_kinematics": False, "joint_state": False}),
        # Diffusion Policy itself (kstar_rl.modules.baselines): its own encoder and U-Net
        ("dp", {"policy": "dp"}),
    ],
    # the robot's state through the graph alone (KStarConfig.graph_state) against the default
    "state": [("kstar", {}), ("graph state", {"tcp_state": False})],
    "demos": [(str(n), {"demos": n}) for n in (20, 50, 100)],
    "chunk": [(str(m), {"chunk": m}) for m in (1, 2, 5)],
    "history": [(str(n), {"history": n}) for n in (0, 1, 2)],
    "lambda": [(str(v), {"loss_lambda": v}) for v in (0.1, 0.5, 0.9)],
    "components": [
        ("full", {}),
        # graph off, kinematics on: with "no graph, no kinematics" it gives the graph's
        # contribution with the kinematic module on and off (not a row of the paper's table)
        ("no graph", {"use_graph": False}),
        ("no kinematics", {"use_kinematics": False}),
        ("no graph, no kinematics", {"use_graph": False, "use_kinematics": False}),
    ],
}


SETTINGS = {
    "imports": IMPORTS,
    "suite": Setting(str, choices=[*SUITES, "all"]),
    "preset": Setting(str, choices=sorted(PRESETS)),
    "variants": Setting(list, item=str, nullable=True),
    "tasks": Setting(list, item=str, choices=lambda: sorted(EXPERTS)),
    "seeds": Setting(list, item=int, minimum=0),
    "demos": COUNT,
    "steps": COUNT,
    "batch_size": COUNT,
    "episodes": COUNT,
    "keptback_seed": Setting(int, minimum=0, nullable=True),
    "finished_only": FLAG,
    "store_from_other_code": FLAG,
    "eval_every": Setting(int, minimum=0),
    "eval_episodes": COUNT,
    "eval_videos": Setting(int, minimum=0),
    "workers": COUNT,
    "anchor_last": FLAG,
    "joint_target": Setting(str, choices=["label", "measured"]),
    "start_weight": Setting(float),
    "task_options": Setting(dict),
    "progress": FLAG,
    "data_dir": Setting(str),
    "out_dir": Setting(str),
    "model": Setting(dict),
}


def cells(cfg: DictConfig) -> list[tuple[str, str, str, dict]]:
    """(suite, variant, task, overrides) for the requested suite(s) and tasks."""
    names = list(SUITES) if cfg.suite == "all" else [cfg.suite]
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        raise ValueError(f"unknown suite {unknown}; expected one of {[*SUITES, 'all']}")
    chosen = cfg.get("variants")
    if chosen is not None:
        known = {v for s in names for v, _ in SUITES[s]}
        missing = [v for v in chosen if v not in known]
        if missing:
            raise ValueError(
                f"unknown variants {missing} for suite {cfg.suite!r}; "
                f"expected some of {sorted(known)}"
            )
    return [
        (s, v, t, o)
        for s in names
        for v, o in SUITES[s]
        if chosen is None or v in chosen
        for t in cfg.tasks
    ]


def cell_folder(out: Path, suite: str, variant: str, task: str, seed: int) -> Path:
    return out / suite / variant.replace(" ", "_").replace(",", "") / task / f"seed{seed}"


def split_demos(cfg: DictConfig, overrides: dict) -> tuple[int, dict]:
    """A variant's demonstration count (the data suite's axis) and its model overrides."""
    overrides = dict(overrides)
    return int(overrides.pop("demos", cfg.demos)), overrides


def split_policy(overrides: dict) -> tuple[str, dict]:
    """A variant's policy (``"kstar"`` unless it names one) and its model overrides."""
    overrides = dict(overrides)
    return overrides.pop("policy", "kstar"), overrides


def for_policy(name: str, model: dict) -> dict:
    """The run's ``model`` overrides that ``name``'s config has (a baseline has its own
    fields: KStar's switches and encoder choices do not apply to it)."""
    if name == "kstar":
        return model
    config = POLICIES[name].preset("cpu")
    fields = {f.name for f in dataclasses.fields(config)}
    out = {k: v for k, v in model.items() if k in fields}
    if isinstance(out.get("vision"), dict):
        vision_fields = {f.name for f in dataclasses.fields(config.vision)}
        out["vision"] = {k: v for k, v in out["vision"].items() if k in vision_fields}
    return out


def plain(value):
    """A setting as plain Python (Hydra's dicts and lists converted), for JSON and comparison."""
    if isinstance(value, DictConfig | ListConfig):
        return OmegaConf.to_container(value, resolve=True)
    return value


def merged_model(cfg: DictConfig, overrides: dict, policy_name: str = "kstar") -> dict:
    """The run's ``model`` overrides (every cell's, those ``policy_name``'s config has) under
    the variant's own; ``vision`` fields merge field by field."""
    model = for_policy(policy_name, plain(cfg.get("model")) or {})
    merged = {**model, **overrides}
    if isinstance(model.get("vision"), dict) and isinstance(overrides.get("vision"), dict):
        merged["vision"] = {**model["vision"], **overrides["vision"]}
    return merged


def run_identity(cfg: DictConfig, task: str, overrides: dict, seed: int) -> tuple:
    """What decides a cell's training and evaluation: overrides equal to the preset's values
    drop out, so that history 2 and the components' "full" are the main KStar run."""
    demos, overrides = split_demos(cfg, overrides)
    name, overrides = split_policy(overrides)
    preset = POLICIES[name].preset(cfg.preset)
    changed = {k: v for k, v in overrides.items() if getattr(preset, k) != v}
    # in image mode "no graph, no kinematics" is the paper's DP-EE, bit for bit: joint_state
    # is inert there (KStarConfig.inert)
    inert = preset.replace(**changed).inert
    changed = {k: v for k, v in changed.items() if k not in inert}
    if name != "kstar":  # another policy's cells never share KStar's
        changed["policy"] = name
    return task, seed, demos, tuple(sorted(changed.items()))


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


def check_trained_alike(cfg: DictConfig, result: dict, result_file: Path) -> None:
    """Refuse to reuse a finished cell that this run would have trained differently."""
    for key, default in TRAINING_KEYS.items():
        if key == "joint_target" and result.get("uses_kinematics") is False:
            continue  # a policy without the kinematic module reads no joint target
        recorded = result.get(key, default)
        wanted = plain(cfg.get(key, default))
        if recorded is not None and recorded != wanted:
            raise ValueError(
                f"{result_file} was trained with {key}={recorded}, but this run asks for "
                f"{key}={wanted}; use a fresh out_dir (or the same {key}) to keep cells apart"
            )


def finished_twin(cfg: DictConfig, identity: tuple, out: Path) -> Path | None:
    """The result file of a finished cell of any suite with the same identity."""
    task, seed = identity[:2]
    for suite, variants in SUITES.items():
        for variant, overrides in variants:
            twin = cell_folder(out, suite, variant, task, seed) / "result.json"
            if twin.exists() and run_identity(cfg, task, overrides, seed) == identity:
                return twin
    return None


def run_cell(
    cfg: DictConfig, suite: str, variant: str, task: str, overrides: dict, seed: int, out: Path
) -> dict | None:
    """Train and evaluate one cell, or reuse its result: its own when it finished before, or
    a twin's (`finished_twin`, recorded as ``same_run_as``) since CPU training is
    deterministic. A finished cell evaluated on fewer than ``episodes`` is evaluated again
    (`reevaluate`), not retrained. None for an unfinished cell when ``finished_only``."""
    folder = cell_folder(out, suite, variant, task, seed)
    result = reused_result(cfg, suite, variant, task, overrides, seed, out, folder)
    if result is None:
        if cfg.get("finished_only"):
            return None
        result = trained_result(cfg, suite, variant, task, overrides, seed, folder)
    return with_keptback(cfg, result, folder, out)


def trained_result(
    cfg: DictConfig, suite: str, variant: str, task: str, overrides: dict, seed: int, folder: Path
) -> dict:
    """Train one cell from its demonstrations and evaluate it (resuming a stopped training)."""
    demos, overrides = split_demos(cfg, overrides)
    policy_name, overrides = split_policy(overrides)
    store = demonstrations(cfg, task, demos)
    log.info(
        "%s / %s / %s seed %d: training %d steps into %s",
        suite,
        variant,
        task,
        seed,
        cfg.steps,
        folder,
    )
    settings = TrainSettings(
        store=str(store),
        preset=cfg.preset,
        policy=policy_name,
        out_dir=str(folder),
        steps=cfg.steps,
        batch_size=cfg.batch_size,
        warmup_steps=min(500, cfg.steps // 10),
        seed=seed,
        resume="latest",
        progress=cfg.progress,
        eval_every=cfg.eval_every,
        eval_episodes=cfg.eval_episodes,
        eval_videos=cfg.eval_videos,
        anchor_last=cfg.anchor_last,
        joint_target=cfg.joint_target,
        start_weight=cfg.start_weight,
        model=merged_model(cfg, overrides, policy_name),
    )
    trained = train(settings)
    result = {
        **evaluation(cfg, task, Path(trained["checkpoint"]), folder),
        "suite": suite,
        "variant": variant,
        "seed": seed,
        "demos": demos,
        **{key: plain(cfg.get(key, default)) for key, default in TRAINING_KEYS.items()},
        "uses_kinematics": bool(settings.model_config("panda", 1).use_kinematics),
        "evaluations": trained["evaluations"],
        **store_provenance(store),
    }
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def reused_result(
    cfg: DictConfig,
    suite: str,
    variant: str,
    task: str,
    overrides: dict,
    seed: int,
    out: Path,
    folder: Path,
) -> dict | None:
    """The cell's own finished result, or its deterministic twin's copied under its name; a
    result on fewer than ``episodes`` is evaluated again; None when the cell must train."""
    result_file = folder / "result.json"
    if result_file.exists():
        result = json.loads(result_file.read_text())
        check_trained_alike(cfg, result, result_file)
        check_same_store(cfg, result, result_file)
        if result["episodes"] >= cfg.episodes:
            return result
        if not result.get("same_run_as"):
            return reevaluate(cfg, folder, result)
    twin = finished_twin(cfg, run_identity(cfg, task, overrides, seed), out)
    if twin is None:
        return None
    origin = json.loads(twin.read_text()).get("same_run_as") or str(twin.parent.relative_to(out))
    trained = out / origin  # the cell that trained: its result is never behind a copy's
    result = json.loads((trained / "result.json").read_text())
    check_trained_alike(cfg, result, trained / "result.json")
    check_same_store(cfg, result, trained / "result.json")
    if result["episodes"] < cfg.episodes:
        result = reevaluate(cfg, trained, result)
    result.update(suite=suite, variant=variant, same_run_as=origin)
    folder.mkdir(parents=True, exist_ok=True)
    result_file.write_text(json.dumps(result, indent=1))
    return result


def observed(cfg: DictConfig):
    """What the run's policies observe: the preset's observation under the ``model`` overrides."""
    return preset_config(cfg.preset, plain(cfg.get("model"))).observation


def task_options(cfg: DictConfig) -> dict:
    """The run's task options (e.g. ``start_posture``: `kstar_rl.envs.arm_variation`), for the
    demonstrations, the training-time and the final evaluations alike."""
    return dict(sorted((plain(cfg.get("task_options")) or {}).items()))


def store_path(cfg: DictConfig, task: str, demos: int) -> Path:
    """Where a cell's demonstrations live: one store per task, count and preset, per zoom
    (the run's ``model`` overrides can zoom a camera, which changes what is recorded) and per
    task option (``task_options``: another scene distribution)."""
    observation = observed(cfg)
    suffix = "" if cfg.preset == "cpu" else f"_{cfg.preset}"
    suffix += "".join(f"_zoom-{camera}{factor:g}" for camera, factor in observation.zoom)
    suffix += "".join(f"_{name}{value:g}" for name, value in task_options(cfg).items())
    return Path(cfg.data_dir) / f"{task}_{demos}{suffix}.zarr"


def demonstrations(cfg: DictConfig, task: str, demos: int) -> Path:
    """The cell's store (`store_path`), collected (or completed) with what the preset's
    policies observe; cells of one task and preset share it."""
    observation = observed(cfg)
    store = store_path(cfg, task, demos)
    store.parent.mkdir(parents=True, exist_ok=True)
    log.info("%s: %d demonstrations in %s", task, demos, store)
    config = CollectionConfig.for_policy(
        task, demos, observation, workers=cfg.workers, task_options=task_options(cfg)
    )
    collect(str(store), config)
    check_store_code(cfg, store)
    return store


def check_store_code(cfg: DictConfig, store: Path) -> None:
    """Refuse a store found by name that other code wrote (its ``collected_by`` commits):
    a cell trained on it would not be what this code's demonstrations give."""
    commits = ZarrStorage(store).attributes.get(COLLECTED_BY, [UNKNOWN])
    others = [c for c in commits if c != code_commit()]
    if others and not cfg.get("store_from_other_code"):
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


def check_same_store(cfg: DictConfig, result: dict, result_file: Path) -> None:
    """Refuse to reuse a finished cell whose demonstrations were not the store now there."""
    recorded = result.get("store_fingerprint")
    store = store_path(cfg, result["task"], result["demos"])
    if recorded is None or not store.exists():
        return
    if store_fingerprint(store) != recorded:
        raise ValueError(
            f"{result_file} was trained on demonstrations with fingerprint {recorded[:12]}, "
            f"but {store} now holds {store_fingerprint(store)[:12]}: use a fresh out_dir, or "
            "delete the cell to train it again"
        )


def evaluation(
    cfg: DictConfig, task: str, checkpoint: Path, folder: Path, first_seed: int = EVAL_SEED_OFFSET
) -> dict:
    """The summary of a checkpoint on ``cfg.episodes`` seeded episodes from ``first_seed``,
    with each episode's outcome (for the bootstrap interval of the gap between policies)."""
    report = evaluate(
        load_policy(checkpoint),
        task,
        cfg.episodes,
        first_seed=first_seed,
        video_episodes=0,
        out_dir=folder,
        workers=cfg.workers,
        task_options=task_options(cfg),
    )
    return summarised(report)


def summarised(report: EvaluationReport) -> dict:
    return {**report.summary(), "outcomes": [e.success for e in report.episodes]}


def check_keptback_seeds(cfg: DictConfig) -> None:
    """The kept-back seeds must not be the first evaluation's (checked before anything runs)."""
    first = cfg.get("keptback_seed")
    if (
        first is not None
        and first < EVAL_SEED_OFFSET + cfg.episodes
        and (EVAL_SEED_OFFSET < first + cfg.episodes)
    ):
        raise ValueError(
            f"keptback_seed={first} overlaps the first evaluation's seeds {EVAL_SEED_OFFSET}.."
            f"{EVAL_SEED_OFFSET + cfg.episodes - 1}; expected a first seed at or above "
            f"{EVAL_SEED_OFFSET + cfg.episodes} or at most {EVAL_SEED_OFFSET - cfg.episodes}"
        )


def with_keptback(cfg: DictConfig, result: dict, folder: Path, out: Path) -> dict:
    """The cell's result with its evaluation on the kept-back seeds (``keptback_seed``), added
    and saved when the run asks for one and the result lacks it (one on more episodes from the
    same seed is kept, as the first evaluation is)."""
    first = cfg.get("keptback_seed")
    if first is None:
        return result
    recorded = result.get("keptback") or {}
    if recorded.get("first_seed") == first and recorded.get("episodes", 0) >= cfg.episodes:
        return result
    origin = result.get("same_run_as")
    trained = out / origin if origin else folder  # a twin's checkpoint is its origin's
    store = store_path(cfg, result["task"], result["demos"])
    result = {**result, "keptback": keptback_evaluation(cfg, result["task"], trained, store)}
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def keptback_evaluation(cfg: DictConfig, task: str, trained: Path, store: Path) -> dict:
    """A checkpoint's summary on ``episodes`` seeds from ``keptback_seed``, seeds no
    demonstration and no first evaluation used: the numbers to report when the first
    evaluation's seeds have been looked at while choosing. Kept in
    ``<cell>/keptback/<task>_evaluation.json`` (what `recipes/evaluate.py` writes there with
    ``out_dir=<cell>/keptback``); a file already there that starts with those seeds is read
    back, one with other seeds is refused rather than overwritten."""
    first, episodes = cfg.keptback_seed, cfg.episodes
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
            **evaluation(cfg, task, trained / "final.pt", trained / "keptback", first),
            "first_seed": first,
        }
    return {**summarised(report), "first_seed": first}


def reevaluate(cfg: DictConfig, folder: Path, result: dict) -> dict:
    """A finished cell evaluated on more episodes than before, without retraining; the seeds
    run from the same first seed, so the earlier episodes are the first of the new ones."""
    earlier = {k: result[k] for k in ("episodes", "success_rate", "success_ci95")}
    result = {**result, **evaluation(cfg, result["task"], folder / "final.pt", folder)}
    result["earlier_evaluations"] = [*result.get("earlier_evaluations", []), earlier]
    (folder / "result.json").write_text(json.dumps(result, indent=1))
    return result


def aggregate(results: list[dict], rate=lambda r: r["success_rate"]) -> dict:
    """(suite, variant, task) -> mean and std of success over seeds (``rate``: which
    evaluation's success a result contributes)."""
    table: dict = {}
    for r in results:
        table.setdefault((r["suite"], r["variant"], r["task"]), []).append(rate(r))
    return {k: (100 * float(np.mean(v)), 100 * float(np.std(v)), len(v)) for k, v in table.items()}


def markdown(
    summary: dict,
    results: list[dict],
    cfg: DictConfig,
    command_line: list[str],
    not_run: list[str] = (),
) -> str:
    lines = [
        "# Reproduction at CPU scale",
        "",
        f"`python recipes/reproduce.py {' '.join(command_line)}`: {cfg.steps} training steps, "
        f"{cfg.demos} demos (unless the suite varies them), {cfg.episodes} evaluation episodes "
        "per seed. Success %, mean ± std over seeds (n = seeds); paper: RLBench2 "
        "(docs/method.md §6).",
        "",
    ]
    kept = all(r.get("keptback") for r in results)  # then a row per variant on those seeds too
    kept_summary = aggregate(results, lambda r: r["keptback"]["success_rate"]) if kept else {}
    for suite in dict.fromkeys(k[0] for k in summary):
        variants = list(dict.fromkeys(k[1] for k in summary if k[0] == suite))
        tasks = list(dict.fromkeys(k[2] for k in summary if k[0] == suite))
        lines += [
            f"## {suite}",
            "",
            "| variant | " + " | ".join(tasks) + " | mean | paper |",
            "|---|" + "---|" * (len(tasks) + 2),
        ]
        rows = [(v, summary, v) for v in variants]
        rows += [(v, kept_summary, f"{v}, kept-back seeds") for v in variants if kept]
        for variant, table, label in rows:
            row, means = [], []
            for task in tasks:
                mean, std, n = table.get((suite, variant, task), (None, None, 0))
                row.append("not run" if n == 0 else f"{mean:.1f} ± {std:.1f} (n={n})")
                if n:
                    means.append(mean)
            paper = PAPER_MAIN.get(variant, {}) if suite == "main" else {}
            if suite == "main":
                paper_text = ", ".join(f"{t} {paper[t]}" for t in tasks if t in paper) or "–"
            else:
                paper_text = str(PAPER_ABLATIONS.get(suite, {}).get(variant, "–"))
            mean_text = f"{np.mean(means):.1f}" if means else "not run"
            lines.append(f"| {label} | " + " | ".join(row) + f" | {mean_text} | {paper_text} |")
        lines.append("")
        lines += gap_lines(results, tasks, suite)
    if not_run:
        lines += ["## Not run", "", *(f"- {cell}" for cell in not_run), ""]
    return "\n".join(lines + cell_lines(results))


def cell_lines(results: list[dict]) -> list[str]:
    """One row per trained cell: its evaluations during training and its final evaluation's
    interval and failure modes, which the means above hide."""
    lines = [
        "## Cells",
        "",
        "| suite | variant | task | seed | during training (step: success %) | success % (95% CI) "
        "| kept-back success % (95% CI) | IK failure % | self-collision % | keyframes / episode "
        "| same run as | commit | store |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def success(summary: dict | None) -> str:
        if not summary:
            return "–"
        low, high = summary["success_ci95"]
        return f"{100 * summary['success_rate']:.0f} ({100 * low:.0f}–{100 * high:.0f})"

    for r in results:
        during = ", ".join(f"{step}: {100 * rate:.0f}" for step, rate in r.get("evaluations", []))
        lines.append(
            f"| {r['suite']} | {r['variant']} | {r['task']} | {r['seed']} | {during or '–'} "
            f"| {success(r)} | {success(r.get('keptback'))} "
            f"| {100 * r['ik_failure_rate']:.0f} | {100 * r['self_collision_rate']:.0f} "
            f"| {r['mean_keyframe_steps']:.1f} | {r.get('same_run_as') or '–'} "
            f"| {r.get('commit', 'not recorded')[:12]} "
            f"| {r.get('store_fingerprint', 'not recorded')[:12]} |"
        )
    return [*lines, ""]


# per suite, the differences its table states with an interval: (minuend, subtrahend, label)
GAPS = {
    "main": [
        ("kstar", "dp_ee", "KStar minus DP-EE"),  # DP-EE: KStar without its joint structure
        ("kstar", "dp", "KStar minus Diffusion Policy"),
    ],
    "components": [
        ("full", "no kinematics", "full minus no kinematics (the kinematic module)"),
        ("full", "no graph, no kinematics", "full minus no graph, no kinematics (both parts)"),
        ("no kinematics", "no graph, no kinematics", "no kinematics minus neither (the graph)"),
    ],
    "state": [("graph state", "kstar", "graph state minus KStar")],
}


def gap_lines(results: list[dict], tasks: list[str], suite: str = "main") -> list[str]:
    """The suite's differences (`GAPS`) in mean success over the tasks, with a bootstrap
    interval, on the first evaluation's seeds and (where every cell has them) the kept-back
    ones; a difference is left out while one of its cells lacks per-episode outcomes (or is
    not run)."""
    lines = []
    seeds = Counter((r["variant"], r["task"]) for r in results if r["suite"] == suite)
    for first, second, label in GAPS.get(suite, []):
        before = len(lines)
        for where, outcomes_of in (
            ("", lambda r: r.get("outcomes")),
            (" on the kept-back seeds", lambda r: (r.get("keptback") or {}).get("outcomes")),
        ):
            outcomes: dict = {}
            for r in results:
                if r["suite"] == suite:
                    outcomes.setdefault((r["variant"], r["task"]), []).append(outcomes_of(r))
            per_policy = [[outcomes.get((v, t), []) for t in tasks] for v in (first, second)]
            if not all(runs and all(runs) for policy in per_policy for runs in policy):
                continue
            gap, low, high = mean_gap_interval(*per_policy)
            lines.append(
                f"{label}{where}, mean over {len(tasks)} "
                f"task{'s' * (len(tasks) != 1)}: {100 * gap:+.1f} points (95% interval "
                f"{100 * low:+.1f} to {100 * high:+.1f}; bootstrap over training seeds, then "
                "episodes)."
            )
        stated = len(lines) > before  # this gap has a line: say when one seed is all it has
        single = [t for t in tasks if min(seeds[(first, t)], seeds[(second, t)]) == 1]
        if stated and single:
            lines.append(
                f"One training seed of {first} or {second} on {', '.join(single)}: there the "
                "interval carries the evaluation's noise only, not the spread between runs."
            )
    return [*lines, ""] if lines else []


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plots(results: list[dict], summary: dict, out: Path) -> list[Path]:
    paths = []
    for suite in dict.fromkeys(k[0] for k in summary):
        keys = [k for k in summary if k[0] == suite]
        tasks = list(dict.fromkeys(k[2] for k in keys))
        variants = list(dict.fromkeys(k[1] for k in keys))
        fig, ax = plt.subplots(figsize=(1.8 + 1.4 * len(tasks), 3.5))
        width = 0.8 / len(variants)
        for i, variant in enumerate(variants):
            values = [summary.get((suite, variant, t), (0, 0, 0)) for t in tasks]
            ax.bar(
                np.arange(len(tasks)) + i * width,
                [v[0] for v in values],
                width,
                yerr=[v[1] for v in values],
                label=variant,
            )
        ax.set(
            xticks=np.arange(len(tasks)) + 0.4 - width / 2,
            xticklabels=tasks,
            ylabel="success %",
            ylim=(0, 105),
            title=f"{suite}",
        )
        ax.legend(fontsize=8)
        paths.append(_save(fig, out / f"{suite}_bars.png"))
        fig, ax = plt.subplots(figsize=(5, 3.5))  # success vs training step (Figure C)
        for r in (r for r in results if r["suite"] == suite and r["evaluations"]):
            steps, rates = np.array(r["evaluations"]).T
            ax.plot(
                steps, 100 * rates, marker=".", label=f"{r['variant']} {r['task']} s{r['seed']}"
            )
        ax.set(xlabel="training step", ylabel="success %", ylim=(0, 105), title=suite)
        ax.legend(fontsize=6)
        paths.append(_save(fig, out / f"{suite}_curves.png"))
    return paths


@hydra.main(config_path="config", config_name="reproduce", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    check_settings(OmegaConf.to_container(cfg, resolve=True), SETTINGS, "reproduce")
    cells(cfg)  # unknown suites and variants, before anything is collected
    check_keptback_seeds(cfg)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command_line = list(hydra.core.hydra_config.HydraConfig.get().overrides.task)
    results, not_run = [], []
    for suite, variant, task, overrides in cells(cfg):
        for seed in cfg.seeds:
            result = run_cell(cfg, suite, variant, task, overrides, seed, out)
            if result is None:
                not_run.append(f"{suite} / {variant} / {task} / seed {seed}")
                log.info(f"{suite:10s} {variant:24s} {task:20s} seed {seed}: not run")
                continue
            results.append(result)
            kept = result.get("keptback")
            log.info(
                f"{suite:10s} {variant:24s} {task:20s} seed {seed}: "
                f"{result['success_rate']:.0%} ({result['episodes']} episodes)"
                + (f"; kept-back seeds {kept['success_rate']:.0%}" if kept else "")
            )
    summary = aggregate(results)
    name = f"results_{cfg.suite}"
    (out / f"{name}.json").write_text(json.dumps(results, indent=1))
    (out / f"{name}.md").write_text(markdown(summary, results, cfg, command_line, not_run))
    for path in plots(results, summary, out):
        log.info(f"plot: {path}")
    log.info(f"table: {out / f'{name}.md'}")


if __name__ == "__main__":
    main()
