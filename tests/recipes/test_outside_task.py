"""A task defined outside the package, registered with `register_task`, runs through
collection -> training -> evaluation at tiny scale, with no edit inside kstar_rl; as a plugin
module (``imports=[touch_block]``) the recipes and their spawn workers accept it too."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from touch_block import TouchBlock, register

from kstar_rl.checkpoints import load_policy
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs import TASKS, BimanualEnv, env_id, register_task
from kstar_rl.envs.experts import EXPERTS, make_expert, rollout
from kstar_rl.evaluation import evaluate
from kstar_rl.plugins import IMPORTS_VARIABLE
from kstar_rl.recipe_settings import SettingsError, check_settings
from kstar_rl.training import TrainSettings, train

ROOT = Path(__file__).resolve().parents[2]
TINY = {"denoiser_hidden": 32, "state_hidden": 32, "fusion_hidden": 32, "graph_hidden": 8,
        "joint_head_hidden": 32}  # fmt: skip


@pytest.fixture(scope="module")
def registered():
    register()
    yield
    TASKS.pop("touch_block")  # other tests see the built-in registries only
    EXPERTS.pop("touch_block")


def test_register_task_refuses_what_it_cannot_run(registered):
    with pytest.raises(TypeError, match="Task subclass"):
        register_task(object)
    with pytest.raises(ValueError, match="taken by TouchBlock"):
        register_task(type("Other", (TouchBlock,), {}))

    class Elsewhere(TouchBlock):
        name = "touch_block_elsewhere"
        robot = "ur5"

    with pytest.raises(ValueError, match=r"'ur5'.*register_scene"):
        register_task(Elsewhere)


def test_an_outside_task_collects_trains_and_evaluates(registered, tmp_path):
    assert env_id("touch_block") == "kstar_rl/TouchBlock-v0"
    env = BimanualEnv("touch_block")
    episodes = [rollout(env, make_expert(env), seed) for seed in range(3)]
    env.close()
    assert all(e.success for e in episodes)

    store = str(tmp_path / "touch_block.zarr")
    collect(store, CollectionConfig("touch_block", 2))
    assert ZarrStorage(store).n_episodes == 2
    result = train(
        TrainSettings(
            store=store, out_dir=str(tmp_path / "run"), steps=3, batch_size=8, warmup_steps=1,
            log_every=1, checkpoint_every=3, progress=False, model=dict(TINY),
        )
    )  # fmt: skip
    report = evaluate(load_policy(result["checkpoint"]), "touch_block", episodes=2)
    summary = report.summary()
    assert summary["episodes"] == 2 and summary["errors"] == 0
    assert np.isfinite(result["losses"][-1][1])


@pytest.mark.slow  # two recipe processes with workers; the in-process test above stays default
def test_a_recipe_imports_the_plugin_and_its_workers_see_the_task(tmp_path):
    """collect_demos with ``imports=[touch_block]``: the task name passes the settings check,
    and both spawn workers (which import the package afresh) build the task."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    env.pop(IMPORTS_VARIABLE, None)
    command = [
        sys.executable, str(ROOT / "recipes" / "collect_demos.py"), "imports=[touch_block]",
        "tasks=[touch_block]", "episodes=2", "workers=2", f"out={tmp_path}", "progress=false",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert ZarrStorage(str(tmp_path / "touch_block.zarr")).n_episodes == 2


def test_without_the_plugin_the_task_is_refused_by_name(monkeypatch):
    path = ROOT / "recipes" / "collect_demos.py"
    spec = importlib.util.spec_from_file_location("collect_demos", path)
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    monkeypatch.delenv(IMPORTS_VARIABLE, raising=False)
    rules = recipe.SETTINGS
    with pytest.raises(SettingsError, match=r"tasks: expected one of .*'touch_block_missing'"):
        check_settings({"imports": [], "tasks": ["touch_block_missing"]}, rules, "collect_demos")
    with pytest.raises(SettingsError, match=r"imports: .*'no_such_plugin_module'"):
        check_settings({"imports": ["no_such_plugin_module"]}, rules, "collect_demos")
    # a module that failed is not handed to workers
    assert "no_such_plugin_module" not in os.environ.get(IMPORTS_VARIABLE, "")


def test_collect_demos_takes_the_zoom_as_a_dict_or_key_by_key():
    """``'zoom={front:2,overhead:2}'`` (reproduce's spelling) and ``+zoom.front=2`` both
    compose, and both pass the recipe's settings check."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    path = ROOT / "recipes" / "collect_demos.py"
    spec = importlib.util.spec_from_file_location("collect_demos", path)
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    spellings = (["zoom={front:2,overhead:2}"], ["+zoom.front=2", "+zoom.overhead=2"], [])
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base=None):
        for overrides in spellings:
            cfg = compose("collect_demos", overrides=overrides)
            settings = OmegaConf.to_container(cfg)
            settings.pop("hydra", None)
            check_settings(settings, recipe.SETTINGS, "collect_demos")
            assert cfg.zoom == ({"front": 2, "overhead": 2} if overrides else None)
