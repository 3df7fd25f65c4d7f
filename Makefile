# Two commands for users: `make demo` and `make test`. Both create .venv and install what is
# missing on first use; later runs skip the install (the stamp tracks pyproject.toml).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
# The CPU build of torch, installed before anything that depends on torch; a bare `torch`
# requirement would otherwise pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0
EXTRAS ?= aloha,lerobot,tensorboard,wandb,mlflow,s3,ray,dev
STAMP := $(VENV)/.kstar-rl-installed
export MUJOCO_GL ?= egl

.PHONY: demo test test-all lint bench mutants install clean

install: $(STAMP)

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -c "import torch" 2>/dev/null || $(PIP) install "$(TORCH_SPEC)"
	$(PIP) install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

demo: $(STAMP)
	$(PY) recipes/demo.py

test: $(STAMP)
	$(PY) -m pytest

test-all: $(STAMP)
	$(PY) -m pytest -m ""

lint: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

bench: $(STAMP)
	$(PY) bench/kinematics.py
	$(PY) bench/env_speed.py
	$(PY) bench/experts.py
	$(PY) bench/keyframes.py
	$(PY) bench/data.py
	$(PY) bench/policy.py
	$(PY) bench/imports.py
	$(PY) bench/sweep_friction.py
	$(PY) bench/action_labels.py
	$(PY) bench/kinematic_targets.py
	$(PY) bench/baselines.py

# mutation testing (pyproject.toml's [tool.mutmut], docs/testing.md): hours for every module;
# MUTANTS="kstar_rl.modules.loss.*" runs one module's mutants (after one pass of the tests)
mutants: $(STAMP)
	OMP_NUM_THREADS=1 $(PY) -m mutmut run --max-children 2 $(MUTANTS)
	$(PY) -m mutmut results

clean:
	rm -rf $(VENV) outputs mutants .pytest_cache .ruff_cache
