"""`recipes/train.py` under torchrun: two CPU processes (gloo) train DistributedDataParallel
replicas on disjoint shards of the store and end with identical weights."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.distributed import DistributedContext, fingerprint, mean_over_ranks
from kstar_rl.training import TrainSettings, load_checkpoint, load_policy, train

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("demos") / "lift_ball.zarr")
    collect(path, CollectionConfig("lift_ball", 4))
    return path


def torchrun(store: str, out: Path, steps: int, *extra: str) -> str:
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        str(ROOT / "recipes" / "train.py"),
        f"store={store}",
        f"out_dir={out}",
        f"steps={steps}",
        "batch_size=4",
        "warmup_steps=1",
        "checkpoint_every=2",
        "progress=false",
        "logger=",
        "+model.denoiser_hidden=32",
        *extra,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # two processes on two cores
    done = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done.stdout


@pytest.fixture(scope="module")
def ddp_run(store, tmp_path_factory) -> tuple[Path, str]:
    """One 4-step run of two ranks (its folder and what it printed), shared by the tests."""
    out = tmp_path_factory.mktemp("ddp")
    return out, torchrun(store, out, 4)


def test_two_ranks_train_identical_replicas_on_their_own_shards(ddp_run):
    out, printed = ddp_run
    ranks = dict(re.findall(r"rank (\d)/2: episodes (\[[^\]]*\]); replicas agree: True", printed))
    assert set(ranks) == {"0", "1"}, printed  # both compared their weights: identical
    assert ranks["0"] == "[0, 2]" and ranks["1"] == "[1, 3]"  # disjoint shards
    state = load_checkpoint(out / "final.pt")
    assert state["step"] == 4 and len(state["rng_by_rank"]) == 2
    assert not torch.equal(*state["rng_by_rank"])  # each rank drew its own noise
    # rank 0's checkpoint loads as a plain single-process policy
    trained = load_policy(out / "final.pt", use_ema=False)
    assert torch.isfinite(fingerprint(trained)).all()


def test_a_distributed_run_resumes_only_with_its_world_size(store, ddp_run):
    out, _ = ddp_run  # its latest.pt holds two ranks' sampling streams
    with pytest.raises(ValueError, match="2 rank"):
        train(
            TrainSettings(
                store=store,
                out_dir=str(out),
                steps=4,
                batch_size=4,
                resume="latest",
                progress=False,
                logger="",
                model={"denoiser_hidden": 32},
            )
        )


def _mean_on_rank(rank: int, init_file: str, results) -> None:
    torch.distributed.init_process_group(
        "gloo", init_method=f"file://{init_file}", rank=rank, world_size=2
    )
    context = DistributedContext(rank, 2)
    losses = torch.tensor([1.0 + rank, 10.0 * (1 + rank)])  # rank 0: [1, 10]; rank 1: [2, 20]
    results[rank] = mean_over_ranks(losses, context).tolist()
    torch.distributed.destroy_process_group()


@pytest.mark.slow  # two spawned ranks; the torchrun run above also logs through it
def test_logged_losses_are_the_mean_over_ranks(tmp_path):
    results = torch.multiprocessing.Manager().dict()
    torch.multiprocessing.spawn(
        _mean_on_rank, args=(str(tmp_path / "init"), results), nprocs=2, join=True
    )
    assert dict(results) == {0: [1.5, 15.0], 1: [1.5, 15.0]}
    assert mean_over_ranks(torch.tensor([3.0]), DistributedContext()).tolist() == [3.0]
