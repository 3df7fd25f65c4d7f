"""Where KStar's training step spends its time beyond DP-EE's (docs/performance.md, "Training
step profile").

    python bench/training_profile.py [--steps 20] [--threads 1]

One training step (forward, backward, fused AdamW) of the CPU preset at batch 64 on the
synthetic Panda batch `bench/policy.py` times, for KStar and DP-EE (KStar without graph,
kinematics and joint angles): the wall time per step on 1 and 2 intra-op threads, then under
`torch.profiler` (on ``--threads``) the self time of each operator kind per step and the
forward time of each top-level part of the network. A FLOP count sees matrix products
only; elementwise operators (activations, normalisation) cost time it does not count, so this
is where a time ratio above the arithmetic ratio comes from.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import time

import torch
from torch.profiler import profile, record_function

from kstar_rl.modules import KStarConfig, KStarDiffuser
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.modules.loss import KStarDiffuserLoss

ELEMENTWISE = ("mish", "layer_norm", "sin", "cos", "tanh", "add", "mul", "sub", "div", "where")


def training_step(config: KStarConfig):
    torch.manual_seed(0)
    model = KStarDiffuser(config)
    batch = policy_batch(batch=64, cameras=(), image_size=None)
    loss_fn = KStarDiffuserLoss(model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-4, fused=True)

    def step():
        model.train()
        losses = loss_fn(batch)
        optimizer.zero_grad()
        (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
        optimizer.step()

    return model, step


def time_parts(model: KStarDiffuser) -> None:
    """Wrap each top-level part's forward in a profiler range named after it."""
    for name, part in model.named_children():
        forward = part.forward

        def timed(*args, _forward=forward, _name=name, **kwargs):
            with record_function(f"part::{_name}"):
                return _forward(*args, **kwargs)

        part.forward = timed


def profiled(config: KStarConfig, steps: int) -> tuple[dict, dict, float]:
    """(ms per step by operator, ms per step by part's forward, total ms per step)."""
    model, step = training_step(config)
    for _ in range(5):
        step()
    time_parts(model)
    with profile() as prof:
        for _ in range(steps):
            step()
    operators, parts = collections.Counter(), {}
    for event in prof.key_averages():
        if event.key.startswith("part::"):
            parts[event.key[6:]] = event.cpu_time_total / steps / 1e3
        elif event.key.startswith("aten::"):
            name = event.key[6:].removesuffix("_backward").removesuffix("_")
            operators[name] += event.self_cpu_time_total / steps / 1e3
    return operators, parts, sum(operators.values())


def wall_ms(steps: dict, repeats: int, threads: int) -> dict:
    """Median wall ms per training step on ``threads`` intra-op threads, round-robin."""
    torch.set_num_threads(threads)
    samples = {name: [] for name in steps}
    for _ in range(repeats):
        for name, step in steps.items():
            start = time.perf_counter()
            step()
            samples[name].append((time.perf_counter() - start) * 1e3)
    return {name: statistics.median(s) for name, s in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    config = KStarConfig.cpu()
    steps = {n: training_step(c)[1] for n, c in (("KStar", config), ("DP-EE", config.dp_ee()))}
    print("| threads | KStar ms / step | DP-EE ms / step | ratio |")
    print("|---|---|---|---|")
    for threads in sorted({1, 2, args.threads}):
        wall = wall_ms(steps, args.steps, threads)
        ratio = wall["KStar"] / wall["DP-EE"]
        print(f"| {threads} | {wall['KStar']:.1f} | {wall['DP-EE']:.1f} | {ratio:.2f}x |")
    torch.set_num_threads(args.threads)
    rows = {
        name: profiled(c, args.steps) for name, c in (("KStar", config), ("DP-EE", config.dp_ee()))
    }
    (k_ops, k_parts, k_total), (d_ops, d_parts, d_total) = rows["KStar"], rows["DP-EE"]
    print(f"\nTraining step, batch 64, {args.threads} thread(s), aten self time per step")
    print("\n| operator (forward + backward) | KStar ms | DP-EE ms | KStar - DP-EE ms |")
    print("|---|---|---|---|")
    for name, ms in sorted(k_ops.items(), key=lambda item: -item[1])[:12]:
        print(
            f"| {name} | {ms:.2f} | {d_ops.get(name, 0.0):.2f} | {ms - d_ops.get(name, 0.0):.2f} |"
        )
    print(f"| all aten | {k_total:.2f} | {d_total:.2f} | {k_total - d_total:.2f} |")
    share = {
        n: sum(ms for op, ms in ops.items() if op.endswith(ELEMENTWISE))
        for n, (ops, _, _) in rows.items()
    }
    matmul = {
        n: sum(ops.get(op, 0.0) for op in ("mm", "addmm", "bmm", "baddbmm"))
        for n, (ops, _, _) in rows.items()
    }
    print(
        f"\nmatrix products: KStar {matmul['KStar']:.2f} ms, DP-EE {matmul['DP-EE']:.2f} ms "
        f"({matmul['KStar'] / matmul['DP-EE']:.2f}x); elementwise: KStar {share['KStar']:.2f} ms, "
        f"DP-EE {share['DP-EE']:.2f} ms; time ratio {k_total / d_total:.2f}x"
    )
    print("\n| part (forward only) | KStar ms | DP-EE ms |")
    print("|---|---|---|")
    for name in sorted(k_parts, key=lambda n: -k_parts[n]):
        print(f"| {name} | {k_parts[name]:.2f} | {d_parts.get(name, 0.0):.2f} |")


if __name__ == "__main__":
    main()
