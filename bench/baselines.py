"""KStar, DP-EE and the Diffusion Policy baseline side by side: size and speed.

    python bench/baselines.py [--repeats 20]

For each preset (``cpu``: low-dim with object poses; ``image_cpu``: two 64 px cameras, KStar
RGB-D, Diffusion Policy RGB), on the same synthetic Panda batch (`policy_batch`): the
parameter count, one training step (forward, backward, AdamW) at the preset's batch size, and
one keyframe at batch 1 with each policy's own sampler and step count. Rows are timed round
robin (one call of each in turn), so a slow spell of the machine hits every row alike.
"""

from __future__ import annotations

import argparse

import torch
from policy import round_robin  # bench/policy.py: the same round-robin timing
from torchrl.envs.utils import ExplorationType, set_exploration_type

from kstar_rl.modules import KStarActor
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.modules.policies import build_policy, loss_for
from kstar_rl.training import PRESETS
from kstar_rl.training.settings import preset_config

VARIANTS = (  # (row, policy, what changes in the preset's config)
    ("KStar", "kstar", "full"),
    ("DP-EE (KStar without joint structure)", "kstar", "dp_ee"),
    ("Diffusion Policy", "dp", "full"),
)


def config_of(preset: str, policy: str, variant: str):
    config = preset_config(preset, policy_name=policy)
    return config.dp_ee() if variant == "dp_ee" else config


def calls(preset: str) -> tuple[dict, dict]:
    batch_size = PRESETS[preset].batch_size
    out, sizes = {}, {}
    for name, policy, variant in VARIANTS:
        config = config_of(preset, policy, variant)
        cameras = config.observation.cameras
        size = config.observation.image_size or 32
        batch = policy_batch(
            batch=batch_size, history=config.history, chunk=config.chunk, cameras=cameras,
            image_size=size,
        )  # fmt: skip
        torch.manual_seed(0)
        model = build_policy(config)
        loss_fn = loss_for(model)
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4, fused=True)
        sizes[name] = sum(p.numel() for p in model.parameters())

        def train_step(batch=batch, loss_fn=loss_fn, optimizer=optimizer, model=model):
            model.train()
            losses = loss_fn(batch)
            optimizer.zero_grad()
            (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
            optimizer.step()

        actor = KStarActor(model)
        one = batch[:1].clone()

        def keyframe(actor=actor, one=one, model=model):
            model.eval()
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                actor(one.select("observation").clone())

        out[f"{name}: training step"] = train_step
        out[f"{name}: keyframe"] = keyframe
    return out, sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--presets", nargs="*", default=["cpu", "image_cpu"])
    args = parser.parse_args()
    for preset in args.presets:
        timed, sizes = calls(preset)
        ms = round_robin(timed, args.repeats)
        batch = PRESETS[preset].batch_size
        print(f"\n{preset} (training batch {batch}; keyframe at batch 1)\n")
        print("| policy | parameters | training step (ms) | keyframe (ms) | sampler |")
        print("|---|---|---|---|---|")
        for name, policy, variant in VARIANTS:
            config = config_of(preset, policy, variant)
            print(
                f"| {name} | {sizes[name] / 1e6:.2f} M | {ms[f'{name}: training step']:.1f} | "
                f"{ms[f'{name}: keyframe']:.1f} | {config.sampler} {config.inference_steps} |"
            )


if __name__ == "__main__":
    main()
