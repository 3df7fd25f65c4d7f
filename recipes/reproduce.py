"""The paper's experiments at CPU scale: train and evaluate every cell, then tabulate and plot.

    python recipes/reproduce.py                   # suite=main: KStar vs DP-EE and Diffusion Policy
    python recipes/reproduce.py suite=history tasks=[lift_ball] seeds=[0,1,2]
    python recipes/reproduce.py variants=[dp_ee] seeds=[0,1,2]            # one policy only
    python recipes/reproduce.py suite=all steps=20000 episodes=100
    python recipes/reproduce.py preset=image_cpu batch_size=32 steps=6000 out_dir=outputs/img

Suites (`kstar_rl.experiments.SUITES`): ``main`` (KStar, DP-EE and Diffusion Policy ``dp`` per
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
one out_dir (they share cells: `kstar_rl.experiments.cells.finished_twin`) keep each other's
tables.

Each cell records the commit it was trained at and its store's content fingerprint
(`kstar_rl.data.fingerprint`), both in the cells table. A store found by name that other code
collected (its ``collected_by`` commits) is refused unless ``store_from_other_code=true``; a
finished cell whose store now holds other demonstrations is refused as well.

``preset`` picks the setting (`kstar_rl.training.PRESETS`): ``cpu`` (low-dim with object poses)
or ``image_cpu`` (two 64 px RGB-D cameras, no object poses). Demonstrations are collected as
the preset's policy observes them, into ``<data_dir>/<task>_<demos>[_<preset>].zarr``
(`kstar_rl.experiments.store_path`); an out_dir holds one preset (a cell trained with another
is refused). DP-EE in ``main`` is the KStar without its joint structure (`KStarConfig.dp_ee`:
no joint angles at all); ``dp`` is Diffusion Policy itself (`kstar_rl.modules.baselines`, its
own encoder and U-Net), the paper's DP-EE as its authors built it, which never shares a cell
with KStar's; the components suite's "no graph, no kinematics" is KStar's network with those
parts off (`without_graph_and_kinematics`); in image mode, which reads no joint angle as
state, that is ``dp_ee`` and reuses its cell.

The work is `kstar_rl.experiments`' (suites, cells and their reuse, stores, tables, plots);
this script checks the settings, runs each cell x seed and writes the tables and plots.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
from omegaconf import DictConfig, OmegaConf

from kstar_rl.envs.experts import EXPERTS
from kstar_rl.experiments import (
    SUITES,
    ReproduceSettings,
    aggregate,
    cells,
    check_keptback_seeds,
    markdown,
    plots,
    run_cell,
)
from kstar_rl.recipe_settings import (
    IMPORTS,
    Setting,
    SettingsError,
    check_settings,
    exits_on_bad_settings,
    register_schema,
)

# Hydra sends it (and kstar_rl.experiments' loggers) to the console and to
# <out_dir>/reproduce.log, a line at a time
log = logging.getLogger("reproduce")


register_schema("reproduce_settings", ReproduceSettings)  # every default and value check
# what only the recipe checks (its task names count a plugin's, once ``imports`` loaded it)
SETTINGS = {
    "imports": IMPORTS,
    "tasks": Setting(list, item=str, choices=lambda: sorted(EXPERTS)),
    "suite": Setting(str, choices=[*SUITES, "all"]),
}


@hydra.main(config_path="config", config_name="reproduce", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    check_settings(OmegaConf.to_container(cfg, resolve=True), SETTINGS, "reproduce")
    try:
        settings = ReproduceSettings.from_config(cfg)
    except (TypeError, ValueError) as error:  # the dataclass's own checks, refused alike
        raise SettingsError(f"reproduce: bad settings\n  {error}") from error
    cells(settings)  # unknown suites and variants, before anything is collected
    check_keptback_seeds(settings)
    out = Path(settings.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    command_line = list(hydra.core.hydra_config.HydraConfig.get().overrides.task)
    results, not_run = [], []
    for suite, variant, task, overrides in cells(settings):
        for seed in settings.seeds:
            result = run_cell(settings, suite, variant, task, overrides, seed, out)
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
    name = f"results_{settings.suite}"
    (out / f"{name}.json").write_text(json.dumps(results, indent=1))
    (out / f"{name}.md").write_text(markdown(summary, results, settings, command_line, not_run))
    for path in plots(results, summary, out):
        log.info(f"plot: {path}")
    log.info(f"table: {out / f'{name}.md'}")


if __name__ == "__main__":
    main()
