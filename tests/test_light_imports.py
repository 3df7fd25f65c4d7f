"""What an evaluation worker imports: a low-dim policy's evaluation path never loads
transformers (torch_geometric would, for two type names), matplotlib (pytorch-kinematics would,
for its IK's plots), scipy.stats (diffusers' `from_config` would, with the schedulers it lists
as compatible) or diffusers' pipelines; and the dependencies loaded lean still work."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("transformers", "matplotlib", "scipy.stats", "diffusers.pipelines")

WORKER = f"""
import sys
import torch
import kstar_rl.evaluation
from kstar_rl.modules import KStarConfig, KStarDiffuser
from kstar_rl.modules.example_batch import policy_batch
model = KStarDiffuser(KStarConfig.cpu()).eval()
model.sample(policy_batch(batch=1)["observation"], 2, "ddim")
print(sorted(m for m in {HEAVY!r} if m in sys.modules))
import transformers, matplotlib.pyplot  # still importable afterwards
print(transformers.__name__, matplotlib.pyplot.__name__)
"""

DEFERRED = """
import sys
import kstar_rl.robots.kinematics_library
import pytorch_kinematics.ik as ik
assert "matplotlib" not in sys.modules
assert type(ik.plt).__name__ == "DeferredModule" and ik.plt.__name__ == "matplotlib.pyplot"
colour = ik.cm.GnBu(0.5)  # the stand-in loads the real module on first use
import matplotlib.pyplot
assert ik.plt.figure is matplotlib.pyplot.figure and len(colour) == 4
print("ok")
"""

BEFORE = """
import sys
import matplotlib, transformers
import kstar_rl.robots.kinematics_library, kstar_rl.modules.dense_convolutions
import pytorch_kinematics.ik as ik
assert ik.plt is sys.modules["matplotlib.pyplot"]  # imported before: nothing stands in
print("ok")
"""


def run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_a_low_dim_evaluation_worker_loads_none_of_the_heavy_packages():
    assert run(WORKER).split() == ["[]", "transformers", "matplotlib.pyplot"]


def test_a_deferred_module_loads_the_real_one_on_first_use():
    assert run(DEFERRED).split() == ["ok"]


def test_packages_imported_before_are_kept_as_they_are():
    assert run(BEFORE).split() == ["ok"]
