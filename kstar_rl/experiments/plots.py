"""The reproduction's plots, per suite: success bars per variant and task, and success against
the training step (the supplement's Figure C). matplotlib is imported only when they are drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plots(results: list[dict], summary: dict, out: Path) -> list[Path]:
    """Each suite's bars and curves as PNGs in ``out`` (``<suite>_bars.png``,
    ``<suite>_curves.png``), their paths in order. Drawn on matplotlib ``Figure`` objects,
    which render PNGs with Agg and leave pyplot's global state and backend alone."""
    from matplotlib.figure import Figure

    paths = []
    for suite in dict.fromkeys(k[0] for k in summary):
        keys = [k for k in summary if k[0] == suite]
        tasks = list(dict.fromkeys(k[2] for k in keys))
        variants = list(dict.fromkeys(k[1] for k in keys))
        fig = Figure(figsize=(1.8 + 1.4 * len(tasks), 3.5))
        ax = fig.subplots()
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
        fig = Figure(figsize=(5, 3.5))  # success vs training step (Figure C)
        ax = fig.subplots()
        for r in (r for r in results if r["suite"] == suite and r["evaluations"]):
            steps, rates = np.array(r["evaluations"]).T
            ax.plot(
                steps, 100 * rates, marker=".", label=f"{r['variant']} {r['task']} s{r['seed']}"
            )
        ax.set(xlabel="training step", ylabel="success %", ylim=(0, 105), title=suite)
        ax.legend(fontsize=6)
        paths.append(_save(fig, out / f"{suite}_curves.png"))
    return paths
