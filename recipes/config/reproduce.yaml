# recipes/reproduce.py — the paper's experiments at CPU scale (see the recipe's docstring)
# Every setting, its default and what it does: ReproduceSettings
# (kstar_rl/experiments/settings.py), registered as `reproduce_settings`; nothing is set here
# beyond it. `python recipes/reproduce.py --cfg job` prints them all.
# e.g. suite=components 'tasks=[pick_laptop]' 'seeds=[0,1,2]' episodes=100 keptback_seed=200000
#      preset=image_cpu batch_size=32 steps=6000 +model.vision.encoder=keypoints
#      +task_options.start_posture=0.3 data_dir=data/demos_t out_dir=outputs/reproduce_targets
defaults:
  - reproduce_settings
  - _self_

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
