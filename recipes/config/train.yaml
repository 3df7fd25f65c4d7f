# recipes/train.py — offline training from demonstration stores (python recipes/train.py --help)
# Every setting, its default and what it does: TrainSettings (kstar_rl/training/settings.py),
# registered as `train_settings`; this file sets only what the recipe chooses beyond it
# (tests/recipes/test_settings.py checks that). `python recipes/train.py --cfg job` prints all.
# A preset chooses the policy's config and its training values (PRESETS, same file):
#   cpu        low-dim with object poses; 20k steps, batch 64, lr 2e-4, 500 warmup
#   image_cpu  front + overhead 64 px RGB-D, no object poses; 6k steps, batch 32, lr 3e-4
#   paper      six 256 px RGB-D+points cameras, language; Table D: 150k steps, batch 64,
#              AdamW lr 2e-4, weight decay 1e-6, cosine with 5k warmup
# e.g. preset=image_cpu steps=3000 device=cuda precision=bf16 eval_every=1000 resume=latest
#      +model.use_graph=false +model.history=0 (overrides of the preset's model config)
defaults:
  - train_settings
  - _self_

store: data/demos/lift_ball.zarr   # or a list of stores: multi-task training
out_dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
