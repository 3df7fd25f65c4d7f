"""Offline training of KStar Diffuser (or DP-EE) from a demonstration store.

    python recipes/train.py store=data/demos/lift_ball.zarr steps=20000
    python recipes/train.py preset=image_cpu store=data/demos_image/lift_ball.zarr device=cuda
    python recipes/train.py preset=image_cpu 'store=[data/a.zarr,data/b.zarr]' \
        +model.use_language=true   # one policy, two tasks; the instruction tells them apart
    python recipes/train.py store=... +model.use_graph=false +model.use_kinematics=false  # DP-EE
    python recipes/train.py out_dir=outputs/train/run1 resume=latest   # continue a run exactly
    torchrun --standalone --nproc_per_node 2 recipes/train.py store=... out_dir=...  # DDP

Under torchrun each rank trains a DistributedDataParallel replica on its own shard of the
store's episodes (gloo on CPU, nccl with each rank on its LOCAL_RANK GPU); batch_size is per
rank; rank 0 writes.

Settings: recipes/config/train.yaml (hydra). Writes out_dir/latest.pt (every checkpoint_every
steps), out_dir/final.pt, out_dir/config.json and TorchRL logger files under out_dir/logs.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import hydra
from omegaconf import DictConfig, OmegaConf

from kstar_rl.devices import resolve_device
from kstar_rl.distributed import init_distributed, shutdown_distributed
from kstar_rl.recipe_settings import (
    IMPORTS,
    Setting,
    SettingsError,
    check_settings,
    exits_on_bad_settings,
    register_schema,
)
from kstar_rl.training import TrainSettings, train

# the recipe's own key beside TrainSettings' fields (recipes/config/train.yaml starts from them)
RECIPE_KEYS = {"imports": []}  # modules that register tasks, robots or encoders (docs/extending.md)
register_schema("train_settings", TrainSettings, **RECIPE_KEYS)
# the rest is checked by TrainSettings, before anything is trained or written
SETTINGS = {"imports": IMPORTS, "store": Setting(str, exists=True)}


@hydra.main(config_path="config", config_name="train", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    values = OmegaConf.to_container(cfg, resolve=True)
    imports = values.pop("imports", [])
    stores = values["store"] if isinstance(values["store"], list) else [values["store"]]
    for store in stores:
        check_settings({"imports": imports, "store": store}, SETTINGS, "train")
    try:
        settings = TrainSettings(**values)
    except (TypeError, ValueError) as error:  # the dataclass's own checks, refused alike
        raise SettingsError(f"train: bad settings\n  {error}") from error
    context = init_distributed(resolve_device(settings.device))
    try:
        result = train(settings)
    finally:
        shutdown_distributed(context)
    step, loss = result["losses"][-1]
    if context.enabled:
        print(
            f"rank {result['rank']}/{result['world_size']}: episodes {result['episodes']}; "
            f"replicas agree: {result['replicas_agree']}"
        )
    if context.is_main:
        print(f"trained {step} steps in {result['seconds']:.0f} s; last loss {loss:.4f}")
        print(f"checkpoint: {result['checkpoint']}")


if __name__ == "__main__":
    main()
