"""`recipes/train.py` under torchrun: two CPU processes (gloo) train DistributedDataParallel
replicas on disjoint shards of the store and end with identical weights."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kstar_rl.checkpoints import load_checkpoint, load_policy
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.distributed import DistributedContext, fingerprint, mean_over_ranks
from kstar_rl.training import TrainSettings, train

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("demos") / "lift_ball.zarr")
    collect(path, CollectionConfig("lift_ball", 4))
    return path


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def torchrun(store: str, out: Path, steps: int, *extra: str) -> str:
    """``recipes/train.py`` on two ranks as two machines run it: two torchrun agents
    (``--nnodes 2``) of one process each, meeting at a c10d rendezvous on localhost
    (docs/scaling.md)."""
    endpoint = f"127.0.0.1:{free_port()}"
    launchers = [
        ["--nnodes", "2", "--nproc_per_node", "1", "--rdzv_backend", "c10d",
         "--rdzv_endpoint", endpoint, "--rdzv_id", "kstar-test"]
        for _ in range(2)
    ]  # fmt: skip
    arguments = [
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
    agents = [
        subprocess.Popen(
            [sys.executable, "-m", "torch.distributed.run", *launcher, *arguments],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for launcher in launchers
    ]
    printed = ""
    for agent in agents:
        stdout, stderr = agent.communicate(timeout=600)
        assert agent.returncode == 0, stdout[-3000:] + stderr[-3000:]
        printed += stdout
    return printed


@pytest.fixture(scope="module")
def ddp_run(store, tmp_path_factory) -> tuple[Path, str]:
    """One 4-step run of two ranks on two "nodes" (two torchrun agents, a c10d rendezvous on
    localhost), accumulating two micro-batches per update: its folder and what it printed."""
    out = tmp_path_factory.mktemp("ddp")
    return out, torchrun(store, out, 4, "grad_accumulation=2")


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
