"""Policy speed side by side (docs/performance.md): KStar vs DP-EE vs TorchRL's DiffusionActor.

    python bench/policy.py [--repeats 20] [--threads 2]

On the same synthetic inputs (CPU preset, Panda, history 2, chunk 2): inference latency at
batch 1 for 1, 10 and 100 sampling steps (DDIM), and one training step (forward, backward,
AdamW) at batch 64, in low-dim and image mode (one 64 px RGB-D camera). Graph nodes come from
the `RobotGraphFeatures` transform, as in an env (its own cost is printed below the table).
TorchRL's `DiffusionActor` + `DiffusionBCLoss` at equal sizes (the same flattened low-dim input, the
same 2 x 20 action numbers, its default 256-wide MLP) is the reference.

A second table times the ``image_cpu`` preset as it trains (two 64 px RGB-D cameras, its batch
size, random-shift augmentation on): ms per keyframe at its 10 DDIM steps, one training step,
and training samples per second.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import DiffusionActor
from torchrl.objectives import DiffusionBCLoss

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.robots import make_robot
from kstar_rl.transforms import RobotGraphFeatures

STEPS = (1, 10, 100)


def timed(fn, repeats: int) -> float:
    """Median ms of ``fn()`` after one warm-up call."""
    fn()
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - start) * 1e3)
    return statistics.median(samples)


def timings(
    config: KStarConfig, cameras: tuple, repeats: int, steps: tuple, batch: int = 64
) -> tuple[float, list[float], float]:
    """(parameters in M, ms per keyframe at each of ``steps``, ms per training step)."""
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    size = config.vision.image_size
    one = policy_batch(batch=1, cameras=cameras, image_size=size).select("observation")
    big = policy_batch(batch=batch, cameras=cameras, image_size=size)
    if config.use_graph:  # as deployed: the env's RobotGraphFeatures transform made the nodes
        graph = RobotGraphFeatures(model.robot, config.history)
        one, big = graph(one), graph(big)
    cells = []
    model.eval()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for k in steps:
            actor = KStarActor(model, steps=k, sampler="ddim")
            cells.append(timed(lambda actor=actor: actor(one.clone()), repeats))
    model.train()
    loss_fn = KStarDiffuserLoss(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4)

    def train_step():
        losses = loss_fn(big)
        optimizer.zero_grad()
        (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
        optimizer.step()

    step = timed(train_step, max(3, repeats // 4))
    return sum(p.numel() for p in model.parameters()) / 1e6, cells, step


def kstar_rows(name: str, config: KStarConfig, cameras: tuple, repeats: int) -> list[str]:
    params, cells, step = timings(config, cameras, repeats, STEPS)
    cells.append(step)
    return [f"| {name} | {params:.2f} M | " + " | ".join(f"{c:.1f}" for c in cells) + " |"]


def image_preset_rows(repeats: int) -> list[str]:
    """The image_cpu preset as trained (its batch size; kept in sync with PRESETS)."""
    from kstar_rl.training import PRESETS

    preset = PRESETS["image_cpu"]
    rows = []
    for name, config in (("KStar", preset.model()), ("DP-EE", preset.model().dp_ee())):
        cameras = config.vision.cameras
        params, (keyframe,), step = timings(config, cameras, repeats, (10,), preset.batch_size)
        rows.append(
            f"| {name}, image_cpu ({len(cameras)} x {config.vision.image_size} px RGB-D) "
            f"| {params:.2f} M | {keyframe:.1f} | {preset.batch_size} | {step:.1f} "
            f"| {preset.batch_size / step * 1e3:.0f} |"
        )
    return rows


def torchrl_rows(repeats: int) -> list[str]:
    obs_dim = 3 * (14 + 2 + 14 + 7)  # the flattened low-dim history
    action_dim = 2 * 20
    cells = []
    with set_exploration_type(ExplorationType.RANDOM):
        for steps in STEPS:
            torch.manual_seed(0)
            actor = DiffusionActor(action_dim=action_dim, obs_dim=obs_dim, num_steps=steps)
            td = TensorDict({"observation": torch.randn(1, obs_dim)}, [1])
            cells.append(timed(lambda actor=actor, td=td: actor(td.clone()), repeats))
    torch.manual_seed(0)
    actor = DiffusionActor(action_dim=action_dim, obs_dim=obs_dim, num_steps=100)
    loss_fn = DiffusionBCLoss(actor)
    optimizer = torch.optim.AdamW(loss_fn.parameters(), lr=2e-4)
    batch = TensorDict(
        {"observation": torch.randn(64, obs_dim), "action": torch.randn(64, action_dim)}, [64]
    )

    def train_step():
        loss = loss_fn(batch)["loss_diffusion_bc"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    cells.append(timed(train_step, max(3, repeats // 4)))
    params = sum(p.numel() for p in loss_fn.parameters()) / 1e6
    return [
        f"| TorchRL DiffusionActor (low-dim, DDPM) | {params:.2f} M | "
        + " | ".join(f"{c:.1f}" for c in cells)
        + " |"
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads\n")
    low_dim = KStarConfig.cpu()
    image = KStarConfig.cpu(observation_mode="image")
    cameras = image.vision.cameras
    print("| policy | parameters | 1 step ms | 10 steps ms | 100 steps ms | train step (B=64) ms |")
    print("|---|---|---|---|---|---|")
    rows = [
        *kstar_rows("KStar, low-dim", low_dim, (), args.repeats),
        *kstar_rows("DP-EE, low-dim", low_dim.dp_ee(), (), args.repeats),
        *kstar_rows("KStar, image (1 x 64 px RGB-D)", image, cameras, args.repeats),
        *kstar_rows("DP-EE, image (1 x 64 px RGB-D)", image.dp_ee(), cameras, args.repeats),
        *torchrl_rows(args.repeats),
    ]
    for row in rows:
        print(row)
    print("\n| image preset | parameters | 10 DDIM steps ms | batch | train step ms | samples/s |")
    print("|---|---|---|---|---|---|")
    for row in image_preset_rows(args.repeats):
        print(row)
    graph = RobotGraphFeatures(make_robot("panda"), 2)
    one = policy_batch(batch=1).select("observation")
    ms = timed(lambda: graph(one.clone()), args.repeats)
    print(
        f"\nRobotGraphFeatures transform (FK of 3 timesteps + node features), batch 1: {ms:.2f} ms"
        " per env step, outside the actor's latency above"
    )


if __name__ == "__main__":
    main()
