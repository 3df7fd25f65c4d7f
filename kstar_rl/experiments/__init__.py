"""The paper's experiments at CPU scale, as `recipes/reproduce.py` runs them.

- `kstar_rl.experiments.settings`: a run's settings (`ReproduceSettings`).
- `kstar_rl.experiments.suites`: the suites of variants (`SUITES`), the paper's numbers, the
  cells a run asks for (`cells`) and what decides a cell's training (`run_identity`).
- `kstar_rl.experiments.stores`: a cell's demonstration store and its provenance checks.
- `kstar_rl.experiments.evaluations`: a cell's evaluations, again on more episodes and on the
  kept-back seeds.
- `kstar_rl.experiments.cells`: one cell x seed trained and evaluated, or its finished result
  (or a twin's) reused (`run_cell`).
- `kstar_rl.experiments.tables` and `kstar_rl.experiments.plots`: the markdown tables and the
  PNG plots (matplotlib imported only when they are drawn).
"""

from kstar_rl.experiments.cells import TRAINING_KEYS, run_cell
from kstar_rl.experiments.evaluations import check_keptback_seeds
from kstar_rl.experiments.plots import plots
from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.experiments.stores import demonstrations, store_path, task_options
from kstar_rl.experiments.suites import PAPER_ABLATIONS, PAPER_MAIN, SUITES, cells, run_identity
from kstar_rl.experiments.tables import aggregate, markdown

__all__ = [
    "PAPER_ABLATIONS",
    "PAPER_MAIN",
    "SUITES",
    "TRAINING_KEYS",
    "ReproduceSettings",
    "aggregate",
    "cells",
    "check_keptback_seeds",
    "demonstrations",
    "markdown",
    "plots",
    "run_cell",
    "run_identity",
    "store_path",
    "task_options",
]
