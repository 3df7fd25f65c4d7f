"""Recipe settings are refused by name before anything is collected, trained or written."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from kstar_rl.recipe_settings import (
    COUNT,
    Setting,
    SettingsError,
    check_settings,
    schema_defaults,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    "rule, value, reason",
    [
        (COUNT, "abc", "expected an integer, got 'abc'"),
        (COUNT, True, "expected an integer, got True"),
        (COUNT, 0, "expected >= 1, got 0"),
        (Setting(float, minimum=0.0), "1e-3", "expected a number, got '1e-3'"),
        (Setting(bool), "yes", "expected true or false, got 'yes'"),
        (Setting(str, choices=("a", "b")), "c", "expected one of ['a', 'b'], got 'c'"),
        (Setting(str), None, "expected a value, got null"),
        (Setting(list, item=int, minimum=0), [0, -1], "expected >= 0, got -1"),
        (Setting(list, item=str), "lift_ball", "expected a list, got 'lift_ball'"),
        (Setting(str, exists=True), "/no/such/store.zarr", "no such file or directory"),
    ],
)
def test_a_refused_value_names_itself_and_what_was_expected(rule, value, reason):
    assert reason in rule.problem(value)


def test_accepted_values_and_every_problem_reported_at_once():
    rules = {"steps": COUNT, "lr": Setting(float, minimum=0.0), "task": Setting(str, nullable=True)}
    check_settings({"steps": 3, "lr": 1, "task": None}, rules, "train")
    with pytest.raises(SettingsError) as refused:
        check_settings({"steps": -5, "lr": "abc", "task": None}, rules, "train")
    assert str(refused.value) == (
        "train: bad settings\n  steps: expected >= 1, got -5\n  lr: expected a number, got 'abc'"
    )


@pytest.mark.parametrize(
    "recipe, overrides, named",
    [
        pytest.param(
            "reproduce.py",
            ["steps=-5", "'tasks=[nope]'"],
            ["tasks: expected one of"],
            marks=pytest.mark.slow,  # the same rule checker as collect_demos, another start-up
        ),
        ("collect_demos.py", ["tasks=[nope]", "'zoom=[2]'"], ["tasks:", "zoom:"]),
        # CollectionConfig's own check, after the recipe's
        ("collect_demos.py", ["episodes=abc"], ["episodes must be an integer >= 0, got 'abc'"]),
    ],
)
def test_recipes_refuse_bad_settings_before_writing_data(tmp_path, recipe, overrides, named):
    data = tmp_path / "data"
    command = [sys.executable, str(ROOT / "recipes" / recipe), *[o.strip("'") for o in overrides]]
    command += [f"out={data}"] if recipe == "collect_demos.py" else [f"data_dir={data}"]
    command += [] if recipe == "collect_demos.py" else [f"out_dir={tmp_path / 'out'}"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2  # the message alone, as argparse refuses its arguments
    assert "bad settings" in result.stderr and all(n in result.stderr for n in named)
    assert "Traceback" not in result.stderr and "HYDRA_FULL_ERROR" not in result.stderr
    assert not list(data.glob("*.zarr"))  # nothing collected


def test_a_training_setting_out_of_range_is_its_message_alone_unless_hydra_full_error(tmp_path):
    store = tmp_path / "store.zarr"
    store.mkdir()  # exists: the setting under test is refused first, before the store is read
    command = [sys.executable, str(ROOT / "recipes" / "train.py"), f"store={store}", "steps=0",
               f"out_dir={tmp_path / 'out'}"]  # fmt: skip
    plain = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert "train: bad settings" in plain.stderr and "steps must be an integer >= 1" in plain.stderr
    env = {**os.environ, "HYDRA_FULL_ERROR": "1"}
    full = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert full.returncode != 0 and "Traceback" in full.stderr and "SettingsError" in full.stderr


def recipe_module(name: str):
    """recipes/<name>.py as a module (its schema registered with Hydra, nothing run)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "recipes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# what a recipe's yaml sets beyond its dataclass's defaults, and why
DELIBERATE = {
    "train": {
        "store": "an example store, so that the bare command runs after collect_demos",
        "out_dir": "a fresh timestamped folder per run",
    },
    "reproduce": {},
    "collect_demos": {"episodes": "a required field: 100 per task, the paper's count"},
    "evaluate": {
        "device": "the recipe loads the policy onto the CPU unless told (evaluate: where it is)",
        "out_dir": "reports and videos written, to a timestamped folder",
    },
}


@pytest.mark.parametrize(
    "recipe, settings_class, exclude",
    [
        ("train", "TrainSettings", ()),
        ("evaluate", "EvalSettings", ()),
        ("collect_demos", "CollectionConfig", ("task",)),
        ("reproduce", "ReproduceSettings", ()),
    ],
)
def test_a_recipes_yaml_sets_only_what_differs_from_its_dataclass(recipe, settings_class, exclude):
    module = recipe_module(recipe)
    defaults = schema_defaults(
        getattr(module, settings_class), exclude, **getattr(module, "RECIPE_KEYS", {})
    )
    written = OmegaConf.to_container(OmegaConf.load(ROOT / "recipes" / "config" / f"{recipe}.yaml"))
    assert written.pop("defaults") == [f"{recipe}_settings", "_self_"]
    written.pop("hydra")
    unknown = sorted(set(written) - set(defaults))
    assert not unknown, f"{recipe}.yaml sets keys its schema lacks: {unknown}"
    restated = sorted(k for k, v in written.items() if v == defaults[k] and k not in DELIBERATE)
    assert not restated, f"{recipe}.yaml restates its defaults: {restated}"
    undeclared = sorted(set(written) - set(DELIBERATE[recipe]))
    assert not undeclared, f"{recipe}.yaml overrides {undeclared} without a reason listed here"
    # composed as Hydra composes it: every other key holds the dataclass's default
    with initialize_config_dir(str(ROOT / "recipes" / "config"), version_base=None):
        composed = compose(recipe)
    values = OmegaConf.to_container(composed)
    plain = OmegaConf.to_container(OmegaConf.create(defaults))  # tuples as lists, as composed
    for key, value in plain.items():
        if key not in written and value != "???":
            assert values[key] == value, key
    if recipe == "evaluate":
        assert OmegaConf.is_missing(composed, "checkpoint")  # required, no default
