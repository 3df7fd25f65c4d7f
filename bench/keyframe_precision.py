"""How precisely trained checkpoints place keyframes on their own training windows.

    python bench/keyframe_precision.py CHECKPOINT [CHECKPOINT ...] [--windows 512]
        [--samplers ddim:1 ddim:10 ddpm:10 ddpm:100] [--store HELD_OUT.zarr] [--by-keyframe]
        [--image-reliance]

For a batch of windows from each checkpoint's training store (or ``--store``: demonstrations of
other seeds, for the generalisation gap), the next keyframe sampled by the
(EMA) policy against its label: position error of each arm (cm, median and p90 over arms x
windows) and how often the gripper is on the wrong side of 0.5. For a policy with the kinematic
module, ``H_R (cm)`` is the median distance between the TCPs that FK puts at the joint head's
angles and at the demonstrated ones (the reference pose the denoiser is conditioned on; "–"
without the module). ``--by-keyframe`` splits the error by which keyframe of its episode
the target is. ``--image-reliance`` (image policies) asks whether the first keyframe of an
episode, which only the views can place (every episode starts from the same pose), follows
them: on windows at an episode's start, the views are exchanged between windows of other
episodes and the first keyframe sampled again with the same noise; it prints per arm how far
it moves, how far apart the two episodes' labels are, and the error, with the spread of the
vision feature over those windows. No simulation: it separates a
policy that cannot fit its demonstrations from one that fits them and fails in the scene. Needs
checkpoints (recipes/train.py), so it is not part of ``make bench``.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from kstar_rl.checkpoints import checkpoint_stores, load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.keys import DEPTH, POINTS, RGB
from kstar_rl.modules.action_codec import ENV_ARM_DIM
from kstar_rl.robots import make_robot
from kstar_rl.transforms import InstructionFeatures


def precision(
    checkpoint: str,
    windows: int,
    samplers: list[tuple[str, int]],
    store: str | None = None,
    by_keyframe: bool = False,
    image_reliance: bool = False,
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
    if image_reliance:
        rows.append(reliance_row(model, storage, batch, make_robot(c.robot).arm_names))
    return rows


def reliance_row(
    model, storage: ZarrStorage, batch, arm_names: list[str], windows: int = 128
) -> str:
    """How far the first keyframe moves when the views are exchanged between episode starts
    (the same sampling noise), against how far apart those episodes' labels are."""
    c = model.config
    if not c.vision.cameras or c.observation_mode != "image":
        return "|   image reliance | no cameras | | | | | |"
    first_frames = np.concatenate([[0], storage.episode_ends[:-1]])
    at_start = np.isin(batch["index"][:, c.history].numpy(), first_frames)
    starts = batch[torch.from_numpy(at_start)][:windows]
    observation = starts["observation"]
    exchanged = observation.clone()
    for modality, camera in c.observation.image_keys:
        exchanged[modality, camera] = observation[modality, camera].roll(1, 0)
    with torch.inference_mode():
        first = [
            model.sample(o, 10, "ddim", torch.Generator().manual_seed(0))[0][:, 0]
            for o in (observation, exchanged)
        ]
        newest = {
            m: {cam: observation[m, cam][:, -1] for cam in c.vision.cameras}
            for m in {m for m, _ in c.observation.image_keys}
        }
        spread = model.vision(newest[RGB], newest.get(DEPTH), newest.get(POINTS)).std(0).mean()
    label = starts["action"][:, 0]
    cells = []
    for k in range(len(arm_names)):
        xyz = slice(k * ENV_ARM_DIM, k * ENV_ARM_DIM + 3)
        moved = (first[0][:, xyz] - first[1][:, xyz]).norm(dim=-1).median() * 100
        apart = (label[:, xyz] - label.roll(1, 0)[:, xyz]).norm(dim=-1).median() * 100
        error = (first[0][:, xyz] - label[:, xyz]).norm(dim=-1).median() * 100
        cells.append(f"{arm_names[k]}: moves {moved:.2f}, labels {apart:.2f}, error {error:.2f}")
    return (
        f"|   image reliance, first keyframe (cm) | {len(starts)} episode starts | ddim 10 | "
        f"{'; '.join(cells)} | vision feature spread {spread:.1e} | | |"
    )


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
    parser.add_argument(
        "--image-reliance",
        action="store_true",
        help="whether the first keyframe follows the views (image policies)",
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
        rows = precision(
            checkpoint, args.windows, samplers, args.store, args.by_keyframe, args.image_reliance
        )
        print("\n".join(rows), flush=True)


if __name__ == "__main__":
    main()
