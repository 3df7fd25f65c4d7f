"""LeRobot-format datasets into and out of demonstration stores.

    python recipes/lerobot.py direction=export store=data/demos/lift_ball.zarr \
        dataset=data/lerobot/lift_ball
    python recipes/lerobot.py dataset=data/lerobot/lift_ball store=data/demos/back.zarr
    python recipes/lerobot.py dataset=path/to/aloha_sim_transfer_cube_scripted \
        store=data/demos/aloha_cube.zarr mapping=aloha image_size=64 task=aloha_transfer_cube
    python recipes/lerobot.py dataset=path/to/my_panda_dataset store=data/demos/mine.zarr \
        mapping=path/to/my_panda.yaml

Settings: recipes/config/lerobot.yaml. A foreign dataset (one this recipe did not export)
needs ``mapping``: a preset name (``aloha``) or a YAML file saying where its joints, grippers
and cameras are (docs/data.md, "LeRobot datasets"); ``cameras``, ``image_size`` and ``task``,
when set, override the file's. Episodes
that fail to import are printed with the reason and kept in the store's ``import`` attribute.
"""

from __future__ import annotations

from dataclasses import replace

import hydra
from omegaconf import DictConfig, OmegaConf

from kstar_rl.data.lerobot import LeRobotMapping, export_lerobot, import_lerobot
from kstar_rl.recipe_settings import FLAG, IMPORTS, Setting, check_settings, exits_on_bad_settings

SETTINGS = {
    "imports": IMPORTS,
    "direction": Setting(str, choices=("import", "export")),
    "dataset": Setting(str),
    "store": Setting(str),
    "mapping": Setting(str, nullable=True),
    "cameras": Setting(list, item=str, nullable=True),
    "image_size": Setting(int, minimum=8, nullable=True),
    "task": Setting(str, nullable=True),
    "codec": Setting(str),
    "episodes_per_file": Setting(int, minimum=1),
    "overwrite": FLAG,
}


@hydra.main(config_path="config", config_name="lerobot", version_base=None)
@exits_on_bad_settings
def main(cfg: DictConfig) -> None:
    check_settings(OmegaConf.to_container(cfg, resolve=True), SETTINGS, "lerobot")
    if cfg.direction == "export":
        root = export_lerobot(
            cfg.store,
            cfg.dataset,
            codec=cfg.codec,
            episodes_per_file=int(cfg.episodes_per_file),
            overwrite=bool(cfg.overwrite),
        )
        print(f"wrote {root}")
        return
    mapping = None
    if cfg.mapping is not None:
        mapping = LeRobotMapping.from_file(cfg.mapping)
        if cfg.cameras is not None:
            mapping = mapping.with_cameras(tuple(cfg.cameras))
        overrides = {"image_size": cfg.image_size, "task": cfg.task}
        mapping = replace(mapping, **{k: v for k, v in overrides.items() if v is not None})
    report = import_lerobot(cfg.dataset, cfg.store, mapping=mapping)
    print(f"{cfg.store}: {report.imported} episodes imported, {len(report.failed)} failed")
    for episode, reason in report.failed.items():
        print(f"  episode {episode}: {reason}")


if __name__ == "__main__":
    main()
