"""The reproduction's markdown tables: per suite, each variant's mean success over seeds beside
the paper's (docs/method.md §6), the suite's gaps with a bootstrap interval, and one row per
cell."""

from __future__ import annotations

from collections import Counter

import numpy as np

from kstar_rl.evaluation import mean_gap_interval
from kstar_rl.experiments.settings import ReproduceSettings
from kstar_rl.experiments.suites import PAPER_ABLATIONS, PAPER_MAIN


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
    settings: ReproduceSettings,
    command_line: list[str],
    not_run: list[str] = (),
) -> str:
    lines = [
        "# Reproduction at CPU scale",
        "",
        f"`python recipes/reproduce.py {' '.join(command_line)}`: {settings.steps} training "
        f"steps, {settings.demos} demos (unless the suite varies them), {settings.episodes} "
        "evaluation episodes per seed. Success %, mean ± std over seeds (n = seeds); paper: "
        "RLBench2 (docs/method.md §6).",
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
