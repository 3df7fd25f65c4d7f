"""Stores on an S3-compatible object store: a local S3 server (moto's server mode) started on
127.0.0.1 inside the test; demonstrations collected into ``s3://``, trained from lazily (no
in-memory copy, batches prefetched by threads), and read back equal to a local copy. The
endpoint and credentials come from the usual AWS environment variables."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from kstar_rl.checkpoints import load_checkpoint
from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.training import TrainSettings, train

moto_server = pytest.importorskip("moto.server")
s3fs = pytest.importorskip("s3fs")

URL = "s3://demos/lift_ball.zarr"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def s3():
    """A local S3 server for the module, the AWS variables pointing at it, a bucket."""
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    variables = {
        "AWS_ENDPOINT_URL": f"http://{host}:{port}",
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    saved = {name: os.environ.get(name) for name in variables}
    os.environ.update(variables)
    try:
        s3fs.S3FileSystem(skip_instance_cache=True).mkdir("demos")
        yield variables
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        server.stop()


@pytest.mark.slow  # a recipe subprocess and a server: .ci/run runs it after make test
def test_collect_into_s3_train_lazily_from_it(s3, tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "collect_demos.py"), "tasks=[lift_ball]",
         "episodes=2", "out=s3://demos", f"hydra.run.dir={tmp_path / 'hydra'}", "progress=false"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    assert "2 episodes in s3://demos/lift_ball.zarr" in done.stdout
    remote = ZarrStorage(URL)
    assert remote.n_episodes == 2 and remote.verify() == []
    local = str(tmp_path / "local.zarr")
    collect(local, CollectionConfig("lift_ball", 2))  # the same seeds on disk
    a, b = remote.get(torch.arange(len(remote))), ZarrStorage(local).get(torch.arange(len(remote)))
    for key in ZarrStorage(local).keys:
        np.testing.assert_array_equal(a.get(key).numpy(), b.get(key).numpy(), err_msg=str(key))
    result = train(
        TrainSettings(
            store=URL,
            out_dir=str(tmp_path / "run"),
            steps=3,
            batch_size=4,
            warmup_steps=1,
            log_every=1,
            progress=False,
            eval_videos=0,
            cache=False,
            prefetch=2,
            model={"denoiser_hidden": 64, "state_hidden": 32, "fusion_hidden": 64},
        )
    )
    assert len(result["losses"]) == 3 and all(np.isfinite(v) for _, v in result["losses"])
    assert load_checkpoint(result["checkpoint"])["store"] == URL
