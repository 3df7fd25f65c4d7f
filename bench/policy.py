"""Policy speed side by side (docs/performance.md): KStar vs DP-EE vs TorchRL's DiffusionActor.

    python bench/policy.py [--repeats 30] [--threads 2] [--store IMAGE_STORE] [--no-image]
                           [--no-compile]

On the same synthetic inputs (CPU preset, Panda, history 2, chunk 2): inference latency at
batch 1 for 1, 10 and 100 sampling steps (DDIM), and one training step (forward, backward,
AdamW) at batch 64, in low-dim and image mode (one 64 px RGB-D camera). The policies compute
their graph nodes from the joint angles themselves, as in an evaluation. TorchRL's
`DiffusionActor` + `DiffusionBCLoss` at equal sizes (the same flattened low-dim input, the same
2 x 20 action numbers, its default 256-wide MLP) is the reference; its latency is its faster of
one and ``--threads`` intra-op threads (KStarActor samples a batch of 1 on one thread).

The low-dim policies are also timed with ``KStarActor(compile=True)`` at 10 steps, and their
training steps' arithmetic is counted (`FlopCounterMode`): the KStar / DP-EE ratio of FLOPs is
the floor of the training-time ratio for the same model at the same efficiency.

Rows are timed round-robin (one call of each, repeated), so a slow spell of a shared machine
hits every row alike, and the ratios the targets name are printed against them. The graph
transform is timed twice: as a row of its own, and inside KStar's keyframe calls on a history
sliding by one keyframe per call, where an evaluation runs it.

The ``image_cpu`` preset as it trains, with each vision encoder (the ViT and the keypoint
CNN): ms per keyframe at its 10 DDIM steps, and the real training loop's step (`build_run` /
`train_step`) on an image store, split into replay sampling and the network's update, from the
store cached in memory and read lazily. Without ``--store``, 3 lift_ball demonstrations are
recorded with the preset's cameras into a temporary folder.
"""

from __future__ import annotations

import argparse
import itertools
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import torch
from tensordict import TensorDict
from torch.utils.flop_counter import FlopCounterMode
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import DiffusionActor
from torchrl.objectives import DiffusionBCLoss

from kstar_rl.devices import cpu_threads
from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss
from kstar_rl.modules.config import VISION_ENCODERS
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.robots import make_robot
from kstar_rl.transforms import RobotGraphFeatures

STEPS = (1, 10, 100)
KSTAR, DP_EE = "KStar, low-dim", "DP-EE, low-dim"
POLICIES = (("KStar", False), ("DP-EE", True))  # (name, is DP-EE)
TARGETS = (  # (label, numerator row, denominator row, target ratio)
    ("KStar / DP-EE, low-dim, 10 steps, batch 1", (KSTAR, 10), (DP_EE, 10), 1.3),
    ("KStar / DiffusionActor, low-dim, 10 steps", (KSTAR, 10), ("TorchRL", 10), 3.0),
    ("KStar / DP-EE, low-dim training step, B=64", (KSTAR, "train"), (DP_EE, "train"), 1.25),
)


def round_robin(calls: dict, repeats: int) -> dict:
    """Median ms of each ``calls[name]()``, timed one call of each in turn, after a warm-up."""
    samples: dict = {name: [] for name in calls}
    for fn in calls.values():
        fn()
    for _ in range(repeats):
        for name, fn in calls.items():
            start = time.perf_counter()
            fn()
            samples[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(s) for name, s in samples.items()}


def kstar_calls(
    name: str, config: KStarConfig, cameras: tuple, batch: int = 64, compiled: bool = False
) -> tuple:
    """(parameters in M, {(name, k): keyframe call, (name, "train"): training step})."""
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    size = config.vision.image_size
    one = policy_batch(batch=1, cameras=cameras, image_size=size).select("observation")
    big = policy_batch(batch=batch, cameras=cameras, image_size=size)
    calls: dict = {}
    for k in STEPS:
        actor = KStarActor(model.eval(), steps=k, sampler="ddim")

        def infer(actor=actor):
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                actor(one.clone())

        calls[(name, k)] = infer
    if compiled:  # KStarActor(compile=True) at 10 steps (compiled by the warm-up call)
        fast = KStarActor(model.eval(), steps=10, sampler="ddim", compile=True)

        def infer_compiled():
            with set_exploration_type(ExplorationType.DETERMINISTIC):
                fast(one.clone())

        calls[(name, "compiled")] = infer_compiled
    loss_fn = KStarDiffuserLoss(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4, fused=True)  # as training runs

    def train_step():  # leaves the model in eval mode: the keyframe rows time the call alone
        model.train()
        losses = loss_fn(big)
        optimizer.zero_grad()
        (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
        optimizer.step()
        model.eval()

    calls[(name, "train")] = train_step
    return sum(p.numel() for p in model.parameters()) / 1e6, calls


def torchrl_calls(threads: int) -> tuple:
    obs_dim = 3 * (14 + 2 + 14 + 7)  # the flattened low-dim history
    action_dim = 2 * 20
    calls: dict = {}
    td = TensorDict({"observation": torch.randn(1, obs_dim)}, [1])
    for steps in STEPS:
        torch.manual_seed(0)
        actor = DiffusionActor(action_dim=action_dim, obs_dim=obs_dim, num_steps=steps)
        for count in sorted({1, threads}):

            def infer(actor=actor, count=count):
                with set_exploration_type(ExplorationType.RANDOM), cpu_threads(count):
                    actor(td.clone())

            calls[("TorchRL", steps, count)] = infer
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

    calls[("TorchRL", "train")] = train_step
    return sum(p.numel() for p in loss_fn.parameters()) / 1e6, calls


def graph_calls() -> dict:
    """The transform in an env: a history sliding by one keyframe per call (one FK), and a
    history it has not seen (three FK timesteps)."""
    robot = make_robot("panda")
    carried, fresh = RobotGraphFeatures(robot, 2), RobotGraphFeatures(robot, 2)
    stream = policy_batch(batch=1, history=400)["observation", "joint_pos"][0]
    state = {"t": 0}

    def sliding():
        t = state["t"] = (state["t"] + 1) % (len(stream) - 3)
        carried.node_features(stream[t : t + 3])

    def unseen():
        fresh._carried = None
        fresh.node_features(stream[:3])

    return {"graph sliding": sliding, "graph unseen": unseen}


def graph_in_actor_ms(repeats: int) -> tuple[float, float]:
    """(median ms of the graph transform inside `KStarActor`'s keyframe calls, median ms of
    those calls): the transform where an evaluation runs it, after the previous keyframe's
    denoising, on a history sliding by one keyframe per call."""
    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    actor = KStarActor(model, steps=10, sampler="ddim")
    one = policy_batch(batch=1).select("observation")
    stream = policy_batch(batch=1, history=repeats + 12)["observation", "joint_pos"][0]
    features, inside = model.graph_features, []
    node_features = features.node_features

    def timed(angles):
        start = time.perf_counter()
        nodes = node_features(angles)
        inside.append((time.perf_counter() - start) * 1e3)
        return nodes

    features.node_features, whole = timed, []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for t in range(repeats + 10):
            observation = one.clone()
            observation["observation", "joint_pos"] = stream[t : t + 3][None]
            start = time.perf_counter()
            actor(observation)
            whole.append((time.perf_counter() - start) * 1e3)
    del features.node_features
    return statistics.median(inside[10:]), statistics.median(whole[10:])


def keyframe_flops(calls: dict) -> None:
    """The arithmetic of one keyframe call at 10 steps, batch 1, per policy, and KStar's
    ratios to it: the floor of the latency ratios for calls at the same efficiency (at batch 1
    DiffusionActor's small MLP runs far below its peak, so the floor is not a bound here)."""
    flops = {}
    for key in ((KSTAR, 10), (DP_EE, 10), ("TorchRL", 10, 1)):
        with FlopCounterMode(display=False) as counter:
            calls[key]()
        flops[key[0]] = counter.get_total_flops()
    print("\n| keyframe call, 10 DDIM steps, batch 1 | MFLOP |\n|---|---|")
    for name, count in flops.items():
        print(f"| {name} | {count / 1e6:.2f} |")
    print(
        f"\nKStar's keyframe call in arithmetic: {flops[KSTAR] / flops['TorchRL']:.2f}x "
        f"DiffusionActor's, {flops[KSTAR] / flops[DP_EE]:.2f}x DP-EE's"
    )


def flop_table(calls: dict, ms: dict) -> None:
    """The arithmetic of one low-dim training step (forward and backward, counted by
    `FlopCounterMode`) per policy, and its KStar / DP-EE ratio: the floor of the time ratio
    for a step that runs both at the same efficiency."""
    flops = {}
    for name in (KSTAR, DP_EE):
        with FlopCounterMode(display=False) as counter:
            calls[(name, "train")]()
        flops[name] = counter.get_total_flops()
    print("\n| training step, B=64 | GFLOP | ms | GFLOP/s |\n|---|---|---|---|")
    for name in (KSTAR, DP_EE):
        giga, time_ms = flops[name] / 1e9, ms[(name, "train")]
        print(f"| {name} | {giga:.3f} | {time_ms:.1f} | {giga / time_ms * 1e3:.1f} |")
    floor, measured = flops[KSTAR] / flops[DP_EE], ms[(KSTAR, "train")] / ms[(DP_EE, "train")]
    print(
        f"\nKStar / DP-EE training step: {measured:.2f}x in time, {floor:.2f}x in arithmetic "
        "(the floor at equal efficiency)"
    )


def low_dim_tables(repeats: int, threads: int, image: bool, compiled: bool) -> None:
    low_dim = KStarConfig.cpu()
    rows = [(KSTAR, low_dim, ()), (DP_EE, low_dim.dp_ee(), ())]
    if image:
        config = KStarConfig.cpu(observation_mode="image")
        cams = config.vision.cameras
        rows += [
            ("KStar, image (1 x 64 px RGB-D)", config, cams),
            ("DP-EE, image (1 x 64 px RGB-D)", config.dp_ee(), cams),
        ]
    params, calls = {}, {}
    for name, config, cameras in rows:
        low = name in (KSTAR, DP_EE)
        params[name], made = kstar_calls(name, config, cameras, compiled=compiled and low)
        calls.update(made)
    params["TorchRL"], made = torchrl_calls(threads)
    calls.update(made)
    calls.update(graph_calls())
    ms = round_robin(calls, repeats)
    for steps in STEPS:  # the reference at its better thread count
        ms[("TorchRL", steps)] = min(v for k, v in ms.items() if k[:2] == ("TorchRL", steps))
    print("| policy | parameters | 1 step ms | 10 steps ms | 100 steps ms | train step (B=64) ms |")
    print("|---|---|---|---|---|---|")
    for name in [r[0] for r in rows] + ["TorchRL"]:
        label = "TorchRL DiffusionActor (low-dim, DDPM)" if name == "TorchRL" else name
        cells = [ms[(name, k)] for k in (*STEPS, "train")]
        print(f"| {label} | {params[name]:.2f} M | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
    print("\n| ratio | measured | target | met |\n|---|---|---|---|")
    for label, a, b, target in TARGETS:
        ratio = ms[a] / ms[b]
        print(f"| {label} | {ratio:.2f}x | <= {target}x | {'yes' if ratio <= target else 'no'} |")
    flop_table(calls, ms)
    keyframe_flops(calls)
    if compiled:
        ratio = ms[(KSTAR, "compiled")] / ms[("TorchRL", 10)]
        print(
            f"| KStar (compile=True) / DiffusionActor, 10 steps | {ratio:.2f}x | <= 3.0x | "
            f"{'yes' if ratio <= 3.0 else 'no'} |"
        )
    sliding = ms["graph sliding"]
    print(
        f"| RobotGraphFeatures per env step (sliding history, batch 1) | {sliding:.2f} ms | "
        f"<= 0.3 ms | {'yes' if sliding <= 0.3 else 'no'} |"
    )
    print(f"\nRobotGraphFeatures on a history it has not seen (3 FK timesteps): "
          f"{ms['graph unseen']:.2f} ms")  # fmt: skip
    inside, keyframe = graph_in_actor_ms(repeats)
    print(
        f"RobotGraphFeatures inside KStarActor's keyframe call (sliding history, batch 1, 10 "
        f"DDIM steps): {inside:.2f} ms of {keyframe:.1f} ms (target <= 0.3 ms: "
        f"{'met' if inside <= 0.3 else 'not met'}; the row above runs right after TorchRL's "
        "training step in the round-robin, from cold caches)"
    )
    if compiled:
        print(
            f"KStarActor(compile=True), 10 DDIM steps, batch 1: KStar "
            f"{ms[(KSTAR, 'compiled')]:.1f} ms, DP-EE {ms[(DP_EE, 'compiled')]:.1f} ms "
            f"(eager: {ms[(KSTAR, 10)]:.1f}, {ms[(DP_EE, 10)]:.1f})"
        )


def record_image_store(folder: Path, observation) -> str:
    from kstar_rl.data.collection import CollectionConfig, collect

    path = str(folder / "lift_ball_image.zarr")
    collect(path, CollectionConfig.for_policy("lift_ball", 3, observation))
    return path


def image_tables(repeats: int, store: str | None) -> None:
    """The image_cpu preset: keyframe latency, and the training loop's step on a store."""
    from kstar_rl.training import PRESETS, TrainSettings
    from kstar_rl.training.loop import build_run, train_step
    from kstar_rl.training.settings import preset_config

    preset = PRESETS["image_cpu"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = store or record_image_store(tmp, preset.model().observation)
        print(f"\nimage store: {path if store else '3 lift_ball demonstrations (recorded now)'}\n")
        calls, params = {}, {}
        for (policy, dp_ee), encoder in itertools.product(POLICIES, VISION_ENCODERS):
            name = f"{policy}, {encoder}"
            # the overrides recipes/reproduce.py trains DP-EE with (KStarConfig.dp_ee)
            model = {"use_graph": False, "use_kinematics": False, "joint_state": False}
            model = {**(model if dp_ee else {}), "vision": {"encoder": encoder}}
            config = preset_config("image_cpu", model)
            params[name], made = kstar_calls(name, config, config.vision.cameras)
            calls[(name, "keyframe")] = made[(name, 10)]
            for cache in (True, False):
                settings = TrainSettings(
                    store=path, out_dir=str(tmp / f"{name}-{cache}"), preset="image_cpu",
                    steps=10**6, device="cpu", progress=False, cache=cache,
                    validation_episodes=0, model=model,
                )  # fmt: skip
                run = build_run(settings)
                batches: list = []
                calls[(name, cache, "sample")] = lambda run=run, b=batches: b.append(
                    run.buffer.sample()
                )
                calls[(name, cache, "update")] = lambda run=run, b=batches: train_step(run, b.pop())
        ms = round_robin(calls, max(5, repeats // 3))
    batch = preset.batch_size
    print("| image_cpu preset, encoder | parameters | 10 DDIM steps ms | storage | sampling ms "
          "| update ms | data share | samples/s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name in (f"{p}, {e}" for (p, _), e in itertools.product(POLICIES, VISION_ENCODERS)):
        for cache in (True, False):
            sample, update = ms[(name, cache, "sample")], ms[(name, cache, "update")]
            print(
                f"| {name} | {params[name]:.2f} M | {ms[(name, 'keyframe')]:.1f} | "
                f"{'cached' if cache else 'lazy'} | {sample:.1f} | {update:.1f} | "
                f"{sample / (sample + update):.0%} | {batch / (sample + update) * 1e3:.0f} |"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--store", help="an image store recorded for the image_cpu preset")
    parser.add_argument("--no-image", action="store_true", help="the low-dim rows only")
    parser.add_argument(
        "--no-compile", action="store_true", help="skip the compiled rows (~40 s of compiling)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads\n")
    low_dim_tables(args.repeats, args.threads, not args.no_image, not args.no_compile)
    if not args.no_image:
        image_tables(args.repeats, args.store)


if __name__ == "__main__":
    main()
