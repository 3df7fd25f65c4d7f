"""What an evaluation worker imports: a low-dim policy's evaluation path never loads
transformers (torch_geometric would, for two type names) or diffusers' pipelines."""

from __future__ import annotations

import subprocess
import sys

WORKER = """
import sys
import torch
import kstar_rl.evaluation
from kstar_rl.modules import KStarConfig, KStarDiffuser
from kstar_rl.modules.example_batch import policy_batch
model = KStarDiffuser(KStarConfig.cpu()).eval()
model.sample(policy_batch(batch=1)["observation"], 2, "ddim")
print(sorted(m for m in ("transformers", "diffusers.pipelines") if m in sys.modules))
import transformers  # still importable afterwards
print(transformers.__name__)
"""


def test_a_low_dim_evaluation_worker_loads_neither_transformers_nor_pipelines():
    done = subprocess.run(
        [sys.executable, "-c", WORKER], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["[]", "transformers"]
