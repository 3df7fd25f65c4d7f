"""Scaling backends side by side, in one run (ratios, so machine noise cancels).

    python bench/scaling.py [--episodes 4] [--demos 10] [--batches 50]

1. Evaluation: episodes per minute of one untrained low-dim policy on lift_ball (the same
   seeds, so the same work) through the local backend (1 and 2 workers) and the Ray backend
   (1 and 2 workers, a local Ray started once; its start is not counted, its workers' imports
   are).
2. Lazy window sampling (history 2, chunk 2, batch 64, no in-memory copy) from the same
   demonstrations on local disk and on a local S3 server (moto's server mode on 127.0.0.1),
   with and without TorchRL's prefetch threads.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch

from kstar_rl.data import keyframe_replay_buffer
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarConfig, KStarDiffuser


def evaluation_rows(episodes: int) -> list[tuple[str, float]]:
    import ray

    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    rows = []
    try:
        for backend, workers in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
            started = time.perf_counter()
            report = evaluate(
                model, "lift_ball", episodes, workers=workers, backend=backend,
                video_episodes=0, steps=2,
            )  # fmt: skip
            minutes = (time.perf_counter() - started) / 60
            rows.append((f"{backend}, {workers} worker(s)", len(report.episodes) / minutes))
    finally:
        ray.shutdown()
    return rows


def sampling_rows(demos: int, batches: int) -> list[tuple[str, float]]:
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    os.environ.update(
        AWS_ENDPOINT_URL=f"http://{host}:{port}",
        AWS_ACCESS_KEY_ID="bench",
        AWS_SECRET_ACCESS_KEY="bench",
        AWS_DEFAULT_REGION="us-east-1",
    )
    import s3fs

    s3fs.S3FileSystem(skip_instance_cache=True).mkdir("bench")
    local = os.path.join(tempfile.mkdtemp(), "lift_ball.zarr")
    config = CollectionConfig("lift_ball", demos, cameras=("front",), image_size=64)
    collect(local, config)
    collect("s3://bench/lift_ball.zarr", config)
    rows = []
    try:
        for name, store in (
            ("local disk", local),
            ("S3 (local server)", "s3://bench/lift_ball.zarr"),
        ):
            for prefetch in (None, 4):
                rb = keyframe_replay_buffer(store, batch_size=64, cache=False, prefetch=prefetch)
                rb.sample()  # open, index the windows
                started = time.perf_counter()
                for _ in range(batches):
                    rb.sample()
                seconds = time.perf_counter() - started
                label = f"{name}, prefetch {prefetch or 0}"
                rows.append((label, batches * 64 / seconds))
    finally:
        server.stop()
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--batches", type=int, default=50)
    args = parser.parse_args()
    rows = evaluation_rows(args.episodes)
    base = rows[0][1]
    print("| evaluation backend | episodes / min | vs local, 1 worker |\n|---|---|---|")
    for name, rate in rows:
        print(f"| {name} | {rate:.1f} | {rate / base:.2f}x |")
    rows = sampling_rows(args.demos, args.batches)
    base = rows[0][1]
    print(
        "\n| lazy sampling (batch 64, 64 px camera) | samples / s | vs local disk |\n|---|---|---|"
    )
    for name, rate in rows:
        print(f"| {name} | {rate:.0f} | {rate / base:.2f}x |")


if __name__ == "__main__":
    main()
