"""How precisely trained checkpoints place keyframes on their own training windows.

    python bench/keyframe_precision.py CHECKPOINT [CHECKPOINT ...] [--windows 512]
        [--samplers ddim:1 ddim:10 ddpm:10 ddpm:100] [--store HELD_OUT.zarr] [--by-keyframe]

For a batch of windows from each checkpoint's training store (or ``--store``: demonstrations of
other seeds, for the generalisation gap), the next keyframe sampled by the
(EMA) policy against its label: position error of each arm (cm, median and p90 over arms x
windows) and how often the gripper is on the wrong side of 0.5. For a policy with the kinematic
module, ``H_R (cm)`` is the median distance between the TCPs that FK puts at the joint head's
angles and at the demonstrated ones (the reference pose the denoiser is conditioned on; "–"
without the module). ``--by-keyframe`` splits the error by which keyframe of its episode
the target is. No simulation: it separates a
policy that cannot fit its demonstrations from one that fits them and fails in the scene. Needs
checkpoints (recipes/train.py), so it is not part of ``make bench``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from kstar_rl.checkpoints import checkpoint_stores
from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.modules.action_codec import ENV_ARM_DIM
from kstar_rl.robots import make_robot
from kstar_rl.training import load_checkpoint, load_policy
from kstar_rl.transforms import InstructionFeatures


def precision(
    checkpoint: str,
    windows: int,
    samplers: list[tuple[str, int]],
    store: str | None = None,
    by_keyframe: bool = False,
) -> list[str]:
    model = load_policy(checkpoint, use_ema=True)
    c = model.config
    torch.manual_seed(0)
    storage = ZarrStorage(store or checkpoint_stores(load_checkpoint(checkpoint))[0], cache=True)
    transforms = []
    if c.use_language:  # the windows' own instruction, as in training
        instruction = storage.attributes["instruction"]
        transforms.append(InstructionFeatures(model.instruction_feature(instruction)))
    buffer = keyframe_replay_buffer(
        storage,
        batch_size=windows,
        history=c.history,
        chunk=c.chunk,
        transforms=transforms,
    )
    batch = buffer.sample()
    label = batch["action"][:, 0].unflatten(-1, (-1, ENV_ARM_DIM))
    reference = reference_error(model, batch)
    rows = []
    for kind, steps in samplers:
        sampled, _ = model.sample(
            batch["observation"], steps, kind, torch.Generator().manual_seed(0)
        )
        sampled = sampled[:, 0].unflatten(-1, (-1, ENV_ARM_DIM))
        error = (sampled[..., :3] - label[..., :3]).norm(dim=-1) * 100
        gripper = ((sampled[..., 7] > 0.5) != (label[..., 7] > 0.5)).float().mean()
        rows.append(
            f"| {checkpoint} | {'held out' if store else 'training'} | {kind} {steps} "
            f"| {error.median():.2f} | {error.quantile(0.9):.2f} | {gripper:.1%} | {reference} |"
        )
        if by_keyframe:
            rows += keyframe_rows(storage, batch["index"][:, c.history + 1], error)
    return rows


def keyframe_rows(storage: ZarrStorage, targets: torch.Tensor, error: torch.Tensor) -> list[str]:
    """The error split by which keyframe of its episode the target is (1 = the first after
    the start): whether the tail sits at one keyframe (a grasp) or spreads over all."""
    targets = targets.numpy()
    episodes = np.searchsorted(storage.episode_ends, targets, side="right")
    ordinal = np.array(
        [
            np.searchsorted(storage.keyframes(e), t, side="right")
            for e, t in zip(episodes.tolist(), targets.tolist(), strict=True)
        ]
    )
    arm_names = make_robot(storage.attributes["robot"]).arm_names
    rows = []
    for k in np.unique(ordinal).tolist():
        arms = error[torch.from_numpy(ordinal == k)]  # [windows, arms]
        median = " / ".join(f"{v:.2f}" for v in arms.median(0).values)
        p90 = " / ".join(f"{v:.2f}" for v in arms.quantile(0.9, dim=0))
        label = f"target keyframe {k}, {' / '.join(arm_names)}"
        rows.append(f"|   {label} | {len(arms)} windows | | {median} | {p90} | | |")
    return rows


def reference_error(model, batch) -> str:
    """Median TCP distance (cm) between FK of the joint head's angles and of the demonstrated
    target joints at the next keyframe; "–" for a policy without the kinematic module."""
    with torch.inference_mode():
        predicted = model.condition(batch["observation"]).joints
    if predicted is None:
        return "–"
    fk = model.kinematic_head.kinematics  # the module's own FK, already built
    reached = fk(batch["target_joint_pos"][:, 0].float()).tcp_positions
    distance = (fk(predicted[:, 0]).tcp_positions - reached).norm(dim=-1) * 100
    return f"{distance.median():.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--windows", type=int, default=512)
    parser.add_argument("--store", help="windows from this store instead of the training one")
    parser.add_argument("--samplers", nargs="+", default=["ddim:1", "ddim:10", "ddpm:10"])
    parser.add_argument(
        "--by-keyframe", action="store_true", help="also the error per target keyframe index"
    )
    args = parser.parse_args()
    samplers = []
    for spec in args.samplers:
        kind, _, steps = spec.partition(":")
        if not steps.isdigit():
            parser.error(f"a sampler is KIND:STEPS like ddim:10, got {spec!r}")
        samplers.append((kind, int(steps)))
    print("| checkpoint | windows | sampler | median (cm) | p90 (cm) | gripper wrong | H_R (cm) |")
    print("|---|---|---|---|---|---|---|")
    for checkpoint in args.checkpoints:
        rows = precision(checkpoint, args.windows, samplers, args.store, args.by_keyframe)
        print("\n".join(rows), flush=True)


if __name__ == "__main__":
    main()
