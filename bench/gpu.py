"""The CUDA paths in one run: training with bf16 and compile, closed-loop evaluation, latency.

    python bench/gpu.py                       # on a CUDA machine, about 5 minutes
    python bench/gpu.py --steps 300 --presets paper image_cpu
    python bench/gpu.py --device cpu --tiny   # a smoke run of this script on a CPU (seconds)

For each preset (``paper``: six 256 px RGB-D + point cameras; ``image_cpu``: two 64 px RGB-D
cameras) it records 2 lift_ball demonstrations with the preset's cameras, then trains for
``--steps`` steps at the preset's batch size in four settings (fp32 / bf16 autocast, eager /
``compile=True``) through the library's own `train`, and prints ms per step, samples per
second and peak GPU memory; then the bf16 policy's keyframe latency at batch 1 (eager,
``KStarActor(compile=True)``) and one closed-loop evaluation episode on the device.

The paper preset reads language through a CLIP text model; the machines this runs on have no
network, so language is off unless ``--text-model`` names a local CLIP folder. Nothing in the
test suite needs this script or a GPU. Results go to docs/performance.md ("GPU").
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.checkpoints import load_policy
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarActor
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.training import PRESETS, TrainSettings, train
from kstar_rl.training.settings import preset_config

TASK = "lift_ball"
DEMOS = 2
SETTINGS = [("fp32", False), ("bf16", False), ("fp32", True), ("bf16", True)]


def model_overrides(preset: str, text_model: str | None, tiny: bool) -> dict:
    model: dict = {}
    if preset == "paper":
        model = {"use_language": True, "text_model": text_model} if text_model else {}
        model.setdefault("use_language", False)
    if tiny:  # the smoke run: the preset's cameras at 16 px
        vision = vars(preset_config(preset, {}).vision)
        model["vision"] = {**{k: vision[k] for k in ("cameras",)}, "image_size": 16}
    return model


def record(folder: Path, preset: str, model: dict) -> str:
    store = str(folder / f"{TASK}_{preset}.zarr")
    observation = preset_config(preset, model).observation
    started = time.perf_counter()
    workers = min(DEMOS, os.cpu_count() or 1)
    collect(store, CollectionConfig.for_policy(TASK, DEMOS, observation, workers=workers))
    print(f"{preset}: {DEMOS} demonstrations in {time.perf_counter() - started:.0f} s")
    return store


def training_row(store, out, preset, model, precision, compiled, steps, batch, device) -> dict:
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    settings = TrainSettings(
        store=store,
        out_dir=str(out),
        preset=preset,
        steps=steps,
        batch_size=batch,
        warmup_steps=min(10, steps),
        log_every=max(1, steps // 4),
        checkpoint_every=steps,
        progress=False,
        logger="",
        device=device,
        precision=precision,
        compile=compiled,
        model=model,
    )
    started = time.perf_counter()
    result = train(settings)
    seconds = time.perf_counter() - started
    steady = result["seconds"] / steps  # the loop alone (compilation inside the first steps)
    peak = torch.cuda.max_memory_allocated() / 2**30 if device.startswith("cuda") else 0.0
    return {
        "checkpoint": result["checkpoint"],
        "ms_per_step": 1e3 * steady,
        "samples_per_s": batch / steady,
        "peak_gib": peak,
        "wall_s": seconds,
    }


def latency_ms(model, compiled: bool, device: str, repeats: int = 30) -> float:
    config = model.config
    observation = policy_batch(
        batch=1, cameras=config.vision.cameras, image_size=config.vision.image_size
    ).select("observation")
    observation = observation.to(device)
    actor = KStarActor(model, compile=compiled)
    times = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for k in range(repeats + 3):  # the first calls compile
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            started = time.perf_counter()
            actor(observation.clone())
            if device.startswith("cuda"):
                torch.cuda.synchronize()
            if k >= 3:
                times.append(1e3 * (time.perf_counter() - started))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", nargs="+", default=["paper", "image_cpu"])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--text-model", default=None, help="a local CLIP folder (paper preset)")
    parser.add_argument("--tiny", action="store_true", help="16 px images, batch 4, 2 steps")
    args = parser.parse_args()
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        raise SystemExit("no CUDA device here: run with --device cpu --tiny to check the script")
    steps = 2 if args.tiny else args.steps
    print(f"device: {torch.cuda.get_device_name() if args.device != 'cpu' else 'cpu'}")
    with tempfile.TemporaryDirectory(prefix="kstar_gpu") as scratch:
        folder = Path(scratch)
        print("| preset | precision | compile | ms / step | samples / s | peak GiB | wall s |")
        print("|---|---|---|---|---|---|---|")
        latencies = []
        for preset in args.presets:
            model = model_overrides(preset, args.text_model, args.tiny)
            store = record(folder, preset, model)
            batch = 4 if args.tiny else PRESETS[preset].batch_size
            rows = {}
            for precision, compiled in SETTINGS:
                if args.device == "cpu" and precision == "bf16":
                    continue  # bf16 autocast is the CUDA path
                out = folder / f"{preset}_{precision}_{compiled}"
                row = training_row(
                    store, out, preset, model, precision, compiled, steps, batch, args.device
                )
                rows[precision, compiled] = row
                print(
                    f"| {preset} | {precision} | {compiled} | {row['ms_per_step']:.1f} | "
                    f"{row['samples_per_s']:.0f} | {row['peak_gib']:.2f} | {row['wall_s']:.0f} |"
                )
            trained = rows.get(("bf16", False)) or rows["fp32", False]
            policy = load_policy(trained["checkpoint"], device=args.device)
            eager = latency_ms(policy, False, args.device)
            fast = latency_ms(policy, True, args.device)
            report = evaluate(policy, TASK, 1, device=args.device, video_episodes=0)
            latencies.append((preset, eager, fast, report.episodes[0]))
        print("\n| preset | keyframe ms, eager | keyframe ms, compiled | evaluation episode |")
        print("|---|---|---|---|")
        for preset, eager, fast, episode in latencies:
            outcome = "error" if episode.error else ("success" if episode.success else "failure")
            print(f"| {preset} | {eager:.1f} | {fast:.1f} | {outcome}, seed {episode.seed} |")


if __name__ == "__main__":
    main()
