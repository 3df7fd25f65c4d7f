"""The paper's experiments as suites of variants, and what decides a cell's training.

A suite is a list of (variant, overrides): ``overrides`` are `KStarConfig` fields, with
``demos`` (the demonstration count) and ``policy`` (another registered policy) besides. A cell is
one (suite, variant, task) trained and evaluated per seed; cells of any suite with the same
`run_identity` are one training.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.modules import KStarConfig
from kstar_rl.modules.policies import POLICIES


def config_changes(variant: Callable[[KStarConfig], KStarConfig]) -> dict:
    """The fields a `KStarConfig` method (``KStarConfig.dp_ee``) sets, as a variant's
    overrides: those where its configuration differs from the default one."""
    base = KStarConfig()
    changed = variant(base)
    return {
        f.name: getattr(changed, f.name)
        for f in dataclasses.fields(base)
        if getattr(changed, f.name) != getattr(base, f.name)
    }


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
    "main": [
        ("kstar", {}),
        # the paper's DP-EE: no graph, no kinematic module, no joint angles
        ("dp_ee", config_changes(KStarConfig.dp_ee)),
        # Diffusion Policy itself (kstar_rl.modules.baselines): its own encoder and U-Net
        ("dp", {"policy": "dp"}),
    ],
    # the robot's state through the graph alone against the default
    "state": [("kstar", {}), ("graph state", config_changes(KStarConfig.graph_state))],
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
        ("no graph, no kinematics", config_changes(KStarConfig.without_graph_and_kinematics)),
    ],
}


def cells(settings: ReproduceSettings) -> list[tuple[str, str, str, dict]]:
    """(suite, variant, task, overrides) for the requested suite(s) and tasks."""
    names = list(SUITES) if settings.suite == "all" else [settings.suite]
    unknown = [n for n in names if n not in SUITES]
    if unknown:
        raise ValueError(f"unknown suite {unknown}; expected one of {[*SUITES, 'all']}")
    chosen = settings.variants
    if chosen is not None:
        known = {v for s in names for v, _ in SUITES[s]}
        missing = [v for v in chosen if v not in known]
        if missing:
            raise ValueError(
                f"unknown variants {missing} for suite {settings.suite!r}; "
                f"expected some of {sorted(known)}"
            )
    return [
        (s, v, t, o)
        for s in names
        for v, o in SUITES[s]
        if chosen is None or v in chosen
        for t in settings.tasks
    ]


def cell_folder(out: Path, suite: str, variant: str, task: str, seed: int) -> Path:
    """Where a cell x seed trains and keeps its result (``<out>/<suite>/<variant>/<task>/seed<n>``,
    the variant's spaces as underscores, its commas dropped)."""
    return out / suite / variant.replace(" ", "_").replace(",", "") / task / f"seed{seed}"


def split_demos(settings: ReproduceSettings, overrides: dict) -> tuple[int, dict]:
    """A variant's demonstration count (the data suite's axis) and its model overrides."""
    overrides = dict(overrides)
    return int(overrides.pop("demos", settings.demos)), overrides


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


def merged_model(settings: ReproduceSettings, overrides: dict, policy_name: str = "kstar") -> dict:
    """The run's ``model`` overrides (every cell's, those ``policy_name``'s config has) under
    the variant's own; ``vision`` fields merge field by field."""
    model = for_policy(policy_name, settings.model or {})
    merged = {**model, **overrides}
    if isinstance(model.get("vision"), dict) and isinstance(overrides.get("vision"), dict):
        merged["vision"] = {**model["vision"], **overrides["vision"]}
    return merged


def run_identity(settings: ReproduceSettings, task: str, overrides: dict, seed: int) -> tuple:
    """What decides a cell's training and evaluation: overrides equal to the preset's values
    drop out, so that history 2 and the components' "full" are the main KStar run."""
    demos, overrides = split_demos(settings, overrides)
    name, overrides = split_policy(overrides)
    preset = POLICIES[name].preset(settings.preset)
    changed = {k: v for k, v in overrides.items() if getattr(preset, k) != v}
    # in image mode "no graph, no kinematics" is the paper's DP-EE, bit for bit: joint_state
    # is inert there (KStarConfig.inert)
    inert = preset.replace(**changed).inert
    changed = {k: v for k, v in changed.items() if k not in inert}
    if name != "kstar":  # another policy's cells never share KStar's
        changed["policy"] = name
    return task, seed, demos, tuple(sorted(changed.items()))
