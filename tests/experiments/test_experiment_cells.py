"""kstar_rl.experiments without training: which cells a run asks for, which of them are one
training, where their stores live, when a finished cell is refused, and the tables and plots."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from kstar_rl.experiments import (
    SUITES,
    ReproduceSettings,
    aggregate,
    cells,
    check_keptback_seeds,
    markdown,
    plots,
    run_identity,
    store_path,
    task_options,
)
from kstar_rl.experiments.cells import check_trained_alike, finished_twin
from kstar_rl.experiments.suites import cell_folder, merged_model

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "recipes" / "config" / "reproduce.yaml"


def settings(*overrides: str) -> ReproduceSettings:
    """The recipe's settings under ``overrides`` (its yaml sets nothing beyond the defaults)."""
    return ReproduceSettings.from_overrides(*overrides)


def test_the_settings_are_plain_checked_values():
    assert set(OmegaConf.load(CONFIG)) == {"defaults", "hydra"}  # nothing beyond the schema
    with pytest.raises(ValueError, match="steps must be an integer >= 1, got -5"):
        settings("steps=-5")
    with pytest.raises(ValueError, match=r"joint_target must be one of \('label', 'measured'\)"):
        settings("joint_target=measure")
    run = settings("tasks=[push_box]", "model.use_graph=false", "unknown=1")
    assert run.tasks == ["push_box"] and type(run.tasks) is list  # plain Python, not Hydra's
    assert run.model == {"use_graph": False} and not hasattr(run, "unknown")
    with pytest.raises(dataclasses.FrozenInstanceError):
        run.steps = 5


def test_the_variants_keep_the_overrides_their_finished_cells_were_trained_with():
    """Derived from KStarConfig's methods, the overrides must stay these: they are part of each
    cell's identity, and a cell with another identity would train again."""
    main = dict(SUITES["main"])
    assert main == {
        "kstar": {},
        "dp_ee": {"use_graph": False, "use_kinematics": False, "joint_state": False},
        "dp": {"policy": "dp"},
    }
    assert dict(SUITES["state"])["graph state"] == {"tcp_state": False}
    assert dict(SUITES["components"]) == {
        "full": {},
        "no graph": {"use_graph": False},
        "no kinematics": {"use_kinematics": False},
        "no graph, no kinematics": {"use_graph": False, "use_kinematics": False},
    }


def test_cells_are_the_suite_s_variants_by_task_and_unknown_names_are_refused():
    run = settings("tasks=[lift_ball,push_box]")
    assert [(s, v, t) for s, v, t, _ in cells(run)] == [
        (s, v, t) for s, v in (("main", "kstar"), ("main", "dp_ee"), ("main", "dp")) for t in
        ("lift_ball", "push_box")
    ]  # fmt: skip
    only = cells(settings("suite=components", "tasks=[lift_ball]", "variants=[full,no graph]"))
    assert [(v, o) for _, v, _, o in only] == [("full", {}), ("no graph", {"use_graph": False})]
    every = cells(settings("suite=all", "tasks=[lift_ball]"))
    assert len(every) == sum(len(variants) for variants in SUITES.values())
    with pytest.raises(ValueError, match=r"unknown variants \['dpee'\] for suite 'main'"):
        cells(settings("variants=[dpee]"))
    with pytest.raises(ValueError, match=r"unknown suite \['nope'\]"):
        cells(settings("suite=nope"))


def test_twins_are_one_training_and_another_policy_never_shares_kstar_s():
    main, components = dict(SUITES["main"]), dict(SUITES["components"])
    low_dim, image = settings(), settings("preset=image_cpu")
    for run in (low_dim, image):
        # the preset's own values drop out: history 2 and "full" are the main KStar cell
        kstar = run_identity(run, "lift_ball", main["kstar"], 0)
        assert run_identity(run, "lift_ball", components["full"], 0) == kstar
        assert run_identity(run, "lift_ball", {"history": 2}, 0) == kstar
        assert run_identity(run, "lift_ball", main["kstar"], 1) != kstar
        assert run_identity(run, "lift_ball", {"demos": 20}, 0) != kstar
        assert run_identity(run, "lift_ball", main["dp"], 0)[-1] == (("policy", "dp"),)
    # image mode reads no joint angle as state: "no graph, no kinematics" is DP-EE there
    neither = components["no graph, no kinematics"]
    assert run_identity(image, "lift_ball", neither, 0) == run_identity(
        image, "lift_ball", main["dp_ee"], 0
    )
    assert run_identity(low_dim, "lift_ball", neither, 0) != run_identity(
        low_dim, "lift_ball", main["dp_ee"], 0
    )


def test_a_finished_twin_of_another_suite_is_found(tmp_path):
    run = settings("tasks=[lift_ball]")
    identity = run_identity(run, "lift_ball", dict(SUITES["components"])["full"], 0)
    assert finished_twin(run, identity, tmp_path) is None
    trained = cell_folder(tmp_path, "main", "kstar", "lift_ball", 0)
    trained.mkdir(parents=True)
    (trained / "result.json").write_text("{}")
    assert finished_twin(run, identity, tmp_path) == trained / "result.json"
    assert cell_folder(tmp_path, "components", "no graph, no kinematics", "lift_ball", 3) == (
        tmp_path / "components" / "no_graph_no_kinematics" / "lift_ball" / "seed3"
    )


def test_stores_are_named_by_preset_zoom_and_task_options():
    assert store_path(settings(), "lift_ball", 20) == Path("data/demos/lift_ball_20.zarr")
    image = settings("preset=image_cpu", "data_dir=d", "model.vision.zoom.front=2")
    assert store_path(image, "push_box", 5).name == "push_box_5_image_cpu_zoom-front2.zarr"
    varied = settings("task_options.start_posture=0.3", "task_options.a=1")
    assert task_options(varied) == {"a": 1, "start_posture": 0.3}  # sorted by name
    assert store_path(varied, "lift_ball", 2).name == "lift_ball_2_a1_start_posture0.3.zarr"


def test_a_finished_cell_trained_otherwise_is_refused():
    run = settings("steps=4")
    recorded = {"steps": 4, "joint_target": "measured", "uses_kinematics": False}
    check_trained_alike(run, recorded, Path("result.json"))  # no kinematic module: no target
    with pytest.raises(ValueError, match="was trained with joint_target=measured, but this run"):
        check_trained_alike(run, {**recorded, "uses_kinematics": True}, Path("result.json"))
    with pytest.raises(ValueError, match="was trained with steps=3, but this run asks for steps=4"):
        check_trained_alike(run, {**recorded, "steps": 3}, Path("result.json"))
    keypoints = settings("model.vision.encoder=keypoints")
    assert merged_model(keypoints, {"vision": {"layers": 1}}) == {
        "vision": {"encoder": "keypoints", "layers": 1}
    }


def test_kept_back_seeds_overlapping_the_first_evaluation_are_refused():
    check_keptback_seeds(settings("episodes=20", "keptback_seed=100020"))
    check_keptback_seeds(settings("episodes=20", "keptback_seed=99980"))
    with pytest.raises(ValueError, match=r"keptback_seed=99981 overlaps .* 100000..100019"):
        check_keptback_seeds(settings("episodes=20", "keptback_seed=99981"))


def result(variant: str, seed: int, success: list[bool]) -> dict:
    rate = sum(success) / len(success)
    return {
        "suite": "main",
        "variant": variant,
        "task": "lift_ball",
        "seed": seed,
        "success_rate": rate,
        "success_ci95": [0.0, 1.0],
        "outcomes": success,
        "episodes": len(success),
        "ik_failure_rate": 0.0,
        "self_collision_rate": 0.0,
        "mean_keyframe_steps": 3.0,
        "evaluations": [[4, rate]],
    }


def test_the_table_states_means_the_paper_the_gap_and_what_did_not_run(tmp_path):
    results = [
        result("kstar", 0, [True, True]),
        result("kstar", 1, [True, False]),
        result("dp_ee", 0, [False, False]),
    ]
    summary = aggregate(results)
    assert summary[("main", "kstar", "lift_ball")] == (75.0, 25.0, 2)
    table = markdown(summary, results, settings("steps=4"), ["steps=4"], ["main / dp / x"])
    assert "`python recipes/reproduce.py steps=4`: 4 training steps, 100 demos" in table
    assert "| kstar | 75.0 ± 25.0 (n=2) | 75.0 | lift_ball 98.7 |" in table
    assert "| dp_ee | 0.0 ± 0.0 (n=1) | 0.0 | lift_ball 59.7 |" in table
    assert "KStar minus DP-EE, mean over 1 task: +75.0 points" in table
    assert "KStar minus Diffusion Policy" not in table  # dp did not run
    assert "One training seed of kstar or dp_ee on lift_ball:" in table
    assert "## Not run\n\n- main / dp / x\n" in table
    assert "| main | kstar | lift_ball | 1 | 4: 50 | 50 (0–100) | – |" in table
    assert "| not recorded | not recorded |" in table
    drawn = plots(results, summary, tmp_path)
    assert drawn == [tmp_path / "main_bars.png", tmp_path / "main_curves.png"]
    assert all(path.read_bytes().startswith(b"\x89PNG") for path in drawn)
    json.dumps(results)  # what the recipe writes beside the table


def test_matplotlib_is_imported_only_when_plots_are_drawn():
    """No module of kstar_rl.experiments imports matplotlib at its top (pytorch_kinematics, which
    the robots import, brings pyplot into the process anyway)."""
    for path in (ROOT / "kstar_rl" / "experiments").glob("*.py"):
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.Import | ast.ImportFrom):
                names = [a.name for a in node.names] + [getattr(node, "module", None) or ""]
                assert not any(n.split(".")[0] == "matplotlib" for n in names), path.name
