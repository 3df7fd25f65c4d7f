"""Can a vision encoder read an object's position from a store's views? A supervised probe.

    python bench/vision_probe.py TRAIN.zarr HELD_OUT.zarr [--encoder vit keypoints]
        [--steps 800]

The image preset's vision encoder (``--encoder``: the ViT, or the keypoint CNN) with a linear
head is trained to regress the first object's table-plane position (x, y of ``object_state``,
a label no policy reads) from the anchor views of TRAIN's keyframe windows, with the preset's
random shift, and scored on HELD_OUT's windows: median and p90 error (cm) at four points of
training. A diagnosis, not a policy: it tells apart views that do not show the object well
enough (the probe fails too) from a policy whose training never learns to read them (the probe
succeeds where the policy's first keyframe ignores the views,
``bench/keyframe_precision.py --image-reliance``). The stores must hold the preset's cameras
and modalities, with object poses (every store the library records has them).
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn

from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.keys import DEPTH, OBJECT_STATE, POINTS, RGB
from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.modules.vision import vision_encoder
from kstar_rl.robots import make_robot


def probe(train: str, held_out: str, encoder: str, steps: int, batch: int = 32) -> list[str]:
    torch.manual_seed(0)
    storages = [ZarrStorage(path, cache=True) for path in (train, held_out)]
    zoom = storages[0].attributes.get("camera_zoom") or {}
    vision = VisionConfig(
        **{**vars(KStarConfig.image_cpu().vision), "encoder": encoder, "zoom": zoom}
    )
    robot = make_robot(storages[0].attributes["robot"])
    training, scoring = (
        keyframe_replay_buffer(s, batch_size=n, history=0, chunk=1)
        for s, n in zip(storages, (batch, 512), strict=True)
    )
    model = vision_encoder(vision, torch.as_tensor(robot.workspace))
    head = nn.Linear(model.out_dim, 2)
    optimizer = torch.optim.AdamW([*model.parameters(), *head.parameters()], lr=3e-4)
    low, high = torch.as_tensor(robot.workspace, dtype=torch.float32)[:, :2]

    def predict(sample):
        o = sample["observation"]
        views = {
            m: {c: o[m, c][:, -1] for c in vision.cameras}
            for m in (RGB, DEPTH, POINTS)
            if (m, vision.cameras[0]) in o.keys(include_nested=True)
        }
        target = 2 * (o[OBJECT_STATE][:, -1, 0, :2] - low) / (high - low) - 1
        return head(model(views[RGB], views.get(DEPTH), views.get(POINTS))), target

    rows, started = [], time.perf_counter()
    for step in range(1, steps + 1):
        model.train()
        predicted, target = predict(training.sample())
        loss = (predicted - target).square().mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if step % max(steps // 4, 1) == 0:
            model.eval()
            with torch.no_grad():
                predicted, target = predict(scoring.sample())
            error = ((predicted - target) * (high - low) / 2).norm(dim=-1) * 100
            rows.append(
                f"| {encoder} | {step} | {error.median():.2f} | {error.quantile(0.9):.2f} "
                f"| {time.perf_counter() - started:.0f} |"
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("train")
    parser.add_argument("held_out")
    parser.add_argument("--encoder", nargs="+", default=["vit", "keypoints"])
    parser.add_argument("--steps", type=int, default=800)
    args = parser.parse_args()
    print(f"training windows: {args.train}; scored on: {args.held_out}")
    print("| encoder | step | held-out error median (cm) | p90 (cm) | seconds |")
    print("|---|---|---|---|---|")
    for encoder in args.encoder:
        print("\n".join(probe(args.train, args.held_out, encoder, args.steps)), flush=True)


if __name__ == "__main__":
    main()
