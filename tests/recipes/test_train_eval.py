"""Training and evaluation at tiny scale, through the entry points users call."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kstar_rl.checkpoints import load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import COLLECTED_BY, CollectionConfig, collect
from kstar_rl.data.fingerprint import store_fingerprint
from kstar_rl.evaluation import EvaluationReport, evaluate, wilson_interval
from kstar_rl.experiments import (
    SUITES,
    ReproduceSettings,
    cells,
    check_keptback_seeds,
    demonstrations,
    markdown,
    run_cell,
    run_identity,
    store_path,
    task_options,
)
from kstar_rl.experiments.stores import check_same_store
from kstar_rl.experiments.suites import merged_model
from kstar_rl.modules import KStarDiffuser
from kstar_rl.modules.pretrained import pretrained_tasks
from kstar_rl.provenance import code_commit
from kstar_rl.training import TrainSettings, build_run, train, train_step

ROOT = Path(__file__).resolve().parents[2]
TINY = {
    "denoiser_hidden": 64,
    "state_hidden": 64,
    "fusion_hidden": 64,
    "graph_hidden": 16,
    "joint_head_hidden": 64,
}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("demos") / "lift_ball.zarr")
    collect(path, CollectionConfig("lift_ball", 2))
    return path


def settings(store, out, steps, **kw):
    return TrainSettings(
        store=store,
        out_dir=str(out),
        steps=steps,
        batch_size=8,
        warmup_steps=2,
        log_every=2,
        checkpoint_every=3,
        progress=False,
        model=dict(TINY),
        eval_videos=kw.pop("eval_videos", 0),
        **kw,
    )


def test_resume_continues_the_same_loss_curve(store, tmp_path):
    straight = train(settings(store, tmp_path / "a", 8, eval_every=4, eval_episodes=1))
    first = train(settings(store, tmp_path / "b", 8, stop_after=5, eval_every=4, eval_episodes=1))
    assert len(first["losses"]) == 5  # as if killed at step 5
    resumed = train(
        settings(store, tmp_path / "b", 8, resume="latest", eval_every=4, eval_episodes=1)
    )
    assert resumed["losses"] == straight["losses"]  # bit for bit, on CPU, evaluations between
    assert [s for s, _ in resumed["evaluations"]] == [4, 8]
    a, b = load_checkpoint(straight["checkpoint"]), load_checkpoint(resumed["checkpoint"])
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=0, atol=0, msg=key)
    assert straight["losses"][-1][1] < straight["losses"][0][1] * 1.5  # finite, not diverging
    csv = list((tmp_path / "a" / "logs").rglob("loss_diffusion.csv"))
    assert csv and len(csv[0].read_text().splitlines()) >= 3


def test_gradient_clipping_bounds_the_gradients_norm(store, tmp_path):
    def gradient_norm(clip):
        torch.manual_seed(0)
        run = build_run(settings(store, tmp_path / str(clip), 1, grad_clip_norm=clip))
        torch.manual_seed(0)
        train_step(run, run.buffer.sample())
        grads = [p.grad for p in run.model.parameters() if p.grad is not None]
        return torch.linalg.vector_norm(torch.stack([g.norm() for g in grads])).item()

    free = gradient_norm(None)
    assert free > 0.1
    assert gradient_norm(free / 10) == pytest.approx(free / 10, rel=1e-4)


def test_a_non_finite_loss_stops_training_before_the_update(store, tmp_path):
    """A batch whose loss is not finite raises, naming the loss and the step, before the
    optimiser, the schedule or the EMA move (nothing of it spreads into the weights)."""
    run = build_run(settings(store, tmp_path / "nan", 2))
    train_step(run, run.buffer.sample())
    batch = run.buffer.sample()
    batch["target_joint_pos"][0, 0, 0] = float("nan")  # the joint term's target
    weights = {k: v.clone() for k, v in run.model.state_dict().items()}
    ema = {k: v.clone() for k, v in run.ema.state_dict().items()}
    rate = run.schedule.get_last_lr()
    with pytest.raises(
        FloatingPointError, match="loss is nan at step 1: stopping before it spreads"
    ):
        train_step(run, batch)
    assert run.step == 1 and len(run.losses) == 1 and run.schedule.get_last_lr() == rate
    for key, value in run.model.state_dict().items():
        torch.testing.assert_close(value, weights[key], rtol=0, atol=0, msg=key)
    for key, value in run.ema.state_dict().items():
        torch.testing.assert_close(value, ema[key], rtol=0, atol=0, msg=key)


def test_a_validation_split_is_held_out_and_the_best_evaluation_kept(store, tmp_path):
    result = train(
        settings(
            store, tmp_path / "v", 4, validation_episodes=1, eval_every=2, eval_episodes=1,
            eval_videos=1,
        )
    )  # fmt: skip
    assert result["episodes"] == [0]  # seed 1, the highest, is held out
    assert [step for step, *_ in result["validation_losses"]] == [2, 4]
    assert all(d > 0 and k >= 0 for _, d, k in result["validation_losses"])
    logged = list((tmp_path / "v" / "logs").rglob("val_loss_diffusion.csv"))
    assert logged and len(logged[0].read_text().splitlines()) == 2
    assert (tmp_path / "v" / "eval" / "step2" / "lift_ball_seed100000.mp4").exists()
    logged_videos = sorted(p.name for p in (tmp_path / "v" / "logs").rglob("videos/*.mp4"))
    assert logged_videos == ["eval_lift_ball_2.mp4", "eval_lift_ball_4.mp4"]  # to the logger
    best = load_checkpoint(tmp_path / "v" / "best.pt")
    rates = dict(result["evaluations"])
    first_best = min(s for s, r in rates.items() if r == max(rates.values()))
    assert best["step"] == first_best and best["best_success"] == max(rates.values())
    with pytest.raises(ValueError, match="would hold out all 2 episodes"):
        train(settings(store, tmp_path / "w", 1, validation_episodes=2))


def test_checkpoint_is_weights_only_and_evaluation_reports(store, tmp_path):
    result = train(settings(store, tmp_path / "t", 3))
    state = torch.load(result["checkpoint"], weights_only=True)  # no pickle needed
    assert state["step"] == 3 and json.loads(state["config"])["robot"] == "panda"
    # the run's shareable policy: the EMA weights, and the task it was trained on
    shared = KStarDiffuser.from_pretrained(result["pretrained"])
    for key, value in load_policy(result["checkpoint"]).state_dict().items():
        torch.testing.assert_close(shared.state_dict()[key], value, rtol=0, atol=0, msg=key)
    assert pretrained_tasks(result["pretrained"]) == ["lift_ball"]
    report = evaluate(
        load_policy(result["checkpoint"]),
        "lift_ball",
        episodes=2,
        video_episodes=1,
        out_dir=tmp_path / "eval",
    )
    summary = report.summary()
    assert summary["episodes"] == 2 and 0 <= summary["success_rate"] <= 1
    assert summary["errors"] == 0 and summary["mean_keyframe_steps"] >= 1
    assert Path(report.video).exists()
    saved = json.loads((tmp_path / "eval" / "lift_ball_evaluation.json").read_text())
    assert [e["seed"] for e in saved["episodes"]] == [100_000, 100_001]
    assert "| lift_ball | 2 |" in report.table()


def test_an_episode_that_raises_is_a_recorded_failure(store, tmp_path):
    model = load_policy(train(settings(store, tmp_path / "t", 1))["checkpoint"])
    calls = {"n": 0}
    original = model.sample

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 1:
            raise RuntimeError("simulated failure")
        return original(*args, **kwargs)

    model.sample = flaky
    report = evaluate(model, "lift_ball", episodes=2, video_episodes=0)
    assert [bool(e.error) for e in report.episodes] == [True, False]
    assert "simulated failure" in report.episodes[0].error and not report.episodes[0].success


@pytest.mark.parametrize("collector", ["sync", pytest.param("multisync", marks=pytest.mark.slow)])
def test_collectors_over_two_workers_evaluate_every_seed_once(store, tmp_path, collector):
    model = load_policy(train(settings(store, tmp_path / "t", 1))["checkpoint"])
    report = evaluate(
        model,
        "lift_ball",
        episodes=3,
        video_episodes=1,
        out_dir=tmp_path / collector,
        workers=2,
        collector=collector,
    )
    assert [e.seed for e in report.episodes] == [100_000, 100_001, 100_002]
    assert all(e.keyframe_steps >= 1 and not e.error for e in report.episodes)
    assert report.video.endswith("lift_ball_seed100000.mp4")  # filmed in its worker


def test_unknown_collector_is_refused(store, tmp_path):
    model = load_policy(train(settings(store, tmp_path / "t", 1))["checkpoint"])
    with pytest.raises(ValueError, match="collector"):
        evaluate(model, "lift_ball", episodes=1, video_episodes=0, collector="async")


def test_wilson_interval():
    low, high = wilson_interval(8, 10)
    assert 0.49 < low < 0.5 and 0.94 < high < 0.95
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_recipe_entry_points(store, tmp_path):
    out = tmp_path / "run"
    command = [
        sys.executable,
        str(ROOT / "recipes" / "train.py"),
        f"store={store}",
        f"out_dir={out}",
        "steps=2",
        "batch_size=4",
        "warmup_steps=1",
        "progress=false",
        "+model.denoiser_hidden=32",
        "+model.use_graph=false",
    ]
    printed = subprocess.run(
        command, capture_output=True, text=True, check=True, timeout=300
    ).stdout
    assert "checkpoint:" in printed and (out / "final.pt").exists()
    assert json.loads((out / "config.json").read_text())["model"]["use_graph"] is False
    command = [
        sys.executable,
        str(ROOT / "recipes" / "evaluate.py"),
        f"checkpoint={out / 'pretrained'}",  # the run's pretrained folder: it names its task
        "episodes=1",
        "video_episodes=0",
        "progress=false",
        f"out_dir={tmp_path / 'eval'}",
    ]
    printed = subprocess.run(
        command, capture_output=True, text=True, check=True, timeout=300
    ).stdout
    assert "| lift_ball | 1 |" in printed


def test_demo_job_at_tiny_scale(tmp_path):
    command = [
        sys.executable,
        str(ROOT / "recipes" / "demo.py"),
        "--demos",
        "2",
        "--steps",
        "3",
        "--episodes",
        "1",
        "--workers",
        "1",
        "--out",
        str(tmp_path),
        "--quiet",
    ]
    printed = subprocess.run(
        command, capture_output=True, text=True, check=True, timeout=600
    ).stdout
    assert "| lift_ball | 1 |" in printed
    assert (tmp_path / "loss.png").exists() and (
        tmp_path / "evaluate" / "lift_ball_seed100000.mp4"
    ).exists()


def reproduce_settings(overrides: list[str]) -> ReproduceSettings:
    """recipes/reproduce.py's settings as hydra composes them from the same overrides."""
    return ReproduceSettings.from_overrides(*overrides)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """One tiny main-suite run of recipes/reproduce.py: its overrides, folder and output."""
    tmp_path = tmp_path_factory.mktemp("reproduce")
    overrides = [
        "suite=main",
        "tasks=[lift_ball]",
        "seeds=[0]",
        "demos=2",
        "steps=4",
        "batch_size=4",
        "episodes=1",
        "keptback_seed=200000",
        "eval_every=4",
        "eval_episodes=1",
        "workers=1",
        f"data_dir={tmp_path / 'data'}",
        f"out_dir={tmp_path / 'out'}",
    ]
    command = [sys.executable, str(ROOT / "recipes" / "reproduce.py"), *overrides]
    printed = subprocess.run(
        command, capture_output=True, text=True, check=True, timeout=600
    ).stdout
    return overrides, tmp_path, printed


def test_reproduce_at_tiny_scale(reproduced):
    overrides, tmp_path, printed = reproduced
    assert "main       kstar" in printed and "main       dp_ee" in printed
    table = (tmp_path / "out" / "results_main.md").read_text()
    assert "| kstar |" in table and "| dp_ee |" in table and "lift_ball 98.7" in table
    assert "| kstar, kept-back seeds |" in table and "| dp_ee, kept-back seeds |" in table
    assert "KStar minus DP-EE, mean over 1 task:" in table
    assert "KStar minus DP-EE on the kept-back seeds, mean over 1 task:" in table
    assert "One training seed of kstar or dp_ee on lift_ball:" in table
    # Diffusion Policy itself, its own cell (never KStar's), and its gap
    assert "main       dp " in printed and "| main | dp | lift_ball | 0 | 4: " in table
    assert "KStar minus Diffusion Policy, mean over 1 task:" in table
    assert "| main | kstar | lift_ball | 0 | 4: " in table  # the per-cell rows
    # progress reaches Hydra's log file a line at a time, not only the console
    assert "main       kstar" in (tmp_path / "out" / "reproduce.log").read_text()
    results = json.loads((tmp_path / "out" / "results_main.json").read_text())
    kept = results[0]["keptback"]
    assert kept["first_seed"] == 200000 and len(kept["outcomes"]) == kept["episodes"] == 1
    kept_file = tmp_path / "out" / "main" / "kstar" / "lift_ball" / "seed0" / "keptback"
    assert [
        e.seed for e in EvaluationReport.read_json(kept_file / "lift_ball_evaluation.json").episodes
    ] == [200000]
    assert {r["variant"] for r in results} == {"kstar", "dp_ee", "dp"}
    assert [s for s, _ in results[0]["evaluations"]] == [4]
    assert (tmp_path / "out" / "main_bars.png").exists()
    assert (tmp_path / "out" / "main_curves.png").exists()
    checkpoint = tmp_path / "out" / "main" / "kstar" / "lift_ball" / "seed0" / "final.pt"
    trained_at = checkpoint.stat().st_mtime_ns

    # the recipe's steps (kstar_rl.experiments), in-process: which cells a run asks for, and a
    # finished cell
    cfg = reproduce_settings(overrides)
    _, variant, task, cell_overrides = cells(cfg)[0]
    again = run_cell(cfg, "main", variant, task, cell_overrides, 0, tmp_path / "out")
    assert again == results[0] and checkpoint.stat().st_mtime_ns == trained_at  # read back
    # kept-back seeds: never the first evaluation's, never another range's file overwritten
    with pytest.raises(ValueError, match=r"keptback_seed=100000 overlaps the first evaluation"):
        check_keptback_seeds(reproduce_settings([*overrides, "keptback_seed=100000"]))
    elsewhere = reproduce_settings([*overrides, "keptback_seed=300000"])
    with pytest.raises(ValueError, match=r"holds seeds 200000..200000, but this run asks for "):
        run_cell(elsewhere, "main", variant, task, cell_overrides, 0, tmp_path / "out")
    with pytest.raises(ValueError, match=r"keptback_seed=0: seeds \[0\] are demonstrations"):
        run_cell(
            reproduce_settings([*overrides, "keptback_seed=0"]),
            "main",
            variant,
            task,
            cell_overrides,
            0,
            tmp_path / "out",
        )
    tabulating = reproduce_settings([*overrides, "finished_only=true"])  # nothing trains
    assert run_cell(tabulating, "main", variant, task, cell_overrides, 1, tmp_path / "out") is None
    assert not (tmp_path / "out" / "main" / "kstar" / "lift_ball" / "seed1").exists()
    assert run_cell(tabulating, "main", variant, task, cell_overrides, 0, tmp_path / "out") == again
    # provenance: each cell records the commit and the store's fingerprint; a store other
    # code collected, or a cell trained on other demonstrations, is refused

    store = tmp_path / "data" / "lift_ball_2.zarr"
    assert results[0]["commit"] == code_commit()
    assert results[0]["store_fingerprint"] == store_fingerprint(store)
    assert f"| {code_commit()[:12]} | {store_fingerprint(store)[:12]} |" in table
    stale = {**results[0], "store_fingerprint": "f" * 64}
    with pytest.raises(ValueError, match="was trained on demonstrations with fingerprint ffff"):
        check_same_store(cfg, stale, tmp_path / "result.json")
    collected_by = ZarrStorage(store).attributes[COLLECTED_BY]
    ZarrStorage(store, mode="a").set_attributes(**{COLLECTED_BY: ["0123abcd"]})
    with pytest.raises(ValueError, match=r"written by other code \(0123abcd; this is"):
        demonstrations(cfg, "lift_ball", 2)
    demonstrations(reproduce_settings([*overrides, "store_from_other_code=true"]), "lift_ball", 2)
    # this code's store again: the next test's suite trains new cells on it
    ZarrStorage(store, mode="a").set_attributes(**{COLLECTED_BY: collected_by})
    listed = markdown({}, [], tabulating, [], ["main / kstar / lift_ball / seed 1"])
    assert "## Not run\n\n- main / kstar / lift_ball / seed 1" in listed
    only = cells(reproduce_settings([*overrides, "variants=[dp_ee]"]))
    assert [v for _, v, _, _ in only] == ["dp_ee"]
    with pytest.raises(ValueError, match=r"unknown variants \['dpee'\]"):
        cells(reproduce_settings([*overrides, "variants=[dpee]"]))
    longer = reproduce_settings([*overrides, "steps=5"])
    with pytest.raises(ValueError, match="was trained with steps=4, but this run asks for steps=5"):
        run_cell(longer, "main", variant, task, cell_overrides, 0, tmp_path / "out")
    # a run-wide model override reaches every cell and is part of what a reused cell matches
    keypoints = reproduce_settings([*overrides, "model.vision.encoder=keypoints"])
    assert merged_model(keypoints, {"use_graph": False}) == {
        "vision": {"encoder": "keypoints"},
        "use_graph": False,
    }
    assert results[0]["model"] == {}
    with pytest.raises(ValueError, match=r"was trained with model=\{\}, but this run asks"):
        run_cell(keypoints, "main", variant, task, cell_overrides, 0, tmp_path / "out")
    # task options (varied start postures): their own store, refused on a cell trained without
    varied = reproduce_settings([*overrides, "task_options={start_posture: 0.3}"])
    assert store_path(varied, task, 2).name == "lift_ball_2_start_posture0.3.zarr"
    assert task_options(varied) == {"start_posture": 0.3}
    with pytest.raises(ValueError, match=r"trained with task_options=\{\}, but this run asks"):
        run_cell(varied, "main", variant, task, cell_overrides, 0, tmp_path / "out")
    # image mode reads no joint angle as state: the components' "no graph, no kinematics" is
    # the main suite's DP-EE there (one training), and a cell of its own in low-dim mode
    dp_ee = dict(SUITES["main"])["dp_ee"]
    neither = dict(SUITES["components"])["no graph, no kinematics"]
    image = reproduce_settings([*overrides, "preset=image_cpu"])
    identity = run_identity
    assert identity(image, task, neither, 0) == identity(image, task, dp_ee, 0)
    assert identity(cfg, task, neither, 0) != identity(cfg, task, dp_ee, 0)


@pytest.mark.slow
def test_another_suite_reuses_the_main_cell_and_evaluates_it_again(reproduced):
    """With more episodes, the main KStar cell is the components suite's "full" twin,
    evaluated again (not retrained); each suite writes its own table."""
    overrides, tmp_path, _ = reproduced
    results = json.loads((tmp_path / "out" / "results_main.json").read_text())
    checkpoint = tmp_path / "out" / "main" / "kstar" / "lift_ball" / "seed0" / "final.pt"
    trained_at = checkpoint.stat().st_mtime_ns
    command = [sys.executable, str(ROOT / "recipes" / "reproduce.py"), *overrides]
    main_table = (tmp_path / "out" / "results_main.md").read_text()
    components = [
        {
            "suite=main": "suite=components",
            "episodes=1": "episodes=2",
            "eval_every=4": "eval_every=0",
        }.get(c, c)
        for c in command
    ]
    printed = subprocess.run(
        components, capture_output=True, text=True, check=True, timeout=600
    ).stdout
    assert printed.count("(2 episodes)") == 4
    assert checkpoint.stat().st_mtime_ns == trained_at
    assert (tmp_path / "out" / "results_main.md").read_text() == main_table
    assert (
        "| components | no kinematics | lift_ball | 0 |"
        in (tmp_path / "out" / "results_components.md").read_text()
    )
    copied = {
        variant: json.loads(
            (
                tmp_path / "out" / "components" / variant / "lift_ball" / "seed0" / "result.json"
            ).read_text()
        ).get("same_run_as")
        for variant in ("full", "no_graph", "no_kinematics", "no_graph_no_kinematics")
    }
    # the preset's own configuration is the main KStar cell; the paper's DP-EE reads no joint
    # angles, so "no graph, no kinematics" (which still does) is a cell of its own
    assert copied == {
        "full": "main/kstar/lift_ball/seed0",
        "no_graph": None,
        "no_kinematics": None,
        "no_graph_no_kinematics": None,
    }
    full = json.loads(
        (
            tmp_path / "out" / "components" / "full" / "lift_ball" / "seed0" / "result.json"
        ).read_text()
    )
    origin = json.loads((checkpoint.parent / "result.json").read_text())
    assert full["same_run_as"] == "main/kstar/lift_ball/seed0"
    assert full["outcomes"] == origin["outcomes"] and len(origin["outcomes"]) == 2
    assert origin["outcomes"][0] == results[0]["outcomes"][0]  # the same first seed
    assert origin["earlier_evaluations"] == [
        {k: results[0][k] for k in ("episodes", "success_rate", "success_ci95")}
    ]


def test_gradient_accumulation_updates_with_the_mean_of_its_micro_batches(store, tmp_path):
    """Two micro-batches accumulated give the mean of the gradients each gives alone (the same
    batches, the same noise: the RNG is consumed in the same order)."""
    torch.manual_seed(0)
    run = build_run(settings(store, tmp_path / "alone", 1))
    first, second = run.buffer.sample(), run.buffer.sample()

    def frozen_run(out, accumulation):  # the gradients kept, no update
        fresh = build_run(settings(store, tmp_path / out, 1, grad_accumulation=accumulation))
        fresh.optimizer.step = lambda: None
        torch.manual_seed(0)
        return fresh

    alone = frozen_run("separate", 1)
    grads = []
    for batch in (first, second):
        train_step(alone, batch)
        grads.append({n: p.grad.clone() for n, p in alone.model.named_parameters()})
    g1, g2 = grads
    together = frozen_run("together", 2)
    logged = train_step(together, [first, second])
    for name, p in together.model.named_parameters():
        torch.testing.assert_close(p.grad, (g1[name] + g2[name]) / 2, msg=name)
    assert logged["loss_diffusion"].ndim == 0 and together.step == 1
    with pytest.raises(ValueError, match="grad_accumulation must be an integer >= 1"):
        settings(store, tmp_path / "bad", 1, grad_accumulation=0)


def test_start_weight_reaches_the_training_sampler(store, tmp_path):
    run = build_run(settings(store, tmp_path / "w", 1, validation_episodes=1, start_weight=3.0))
    sampler = run.buffer.buffers[0].sampler
    assert sampler.start_weight == 3.0
    weights = sampler.weights(run.buffer.buffers[0].storage)
    assert weights[0] == 3.0 and (weights == 3.0).sum() == 1  # one training episode, one start
