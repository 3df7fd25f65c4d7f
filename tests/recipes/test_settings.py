"""Recipe settings are refused by name before anything is collected, trained or written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from kstar_rl.recipe_settings import COUNT, Setting, SettingsError, check_settings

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
            ["steps=-5", "'seeds=[a]'"],
            ["steps: expected >= 1", "seeds:"],
            marks=pytest.mark.slow,  # the same rule checker as collect_demos, another start-up
        ),
        ("collect_demos.py", ["episodes=abc", "tasks=[nope]"], ["episodes:", "tasks:"]),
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
