# recipes/collect_demos.py — scripted-expert demonstrations into Zarr stores, one per task
# Every setting, its default and what it does: CollectionConfig (kstar_rl/data/collection.py)
# and the recipe's own keys (recipes/collect_demos.py), registered as `collect_demos_settings`;
# this file sets only what the recipe chooses beyond them.
# e.g. 'tasks=[lift_ball]' workers=2 preset=image_cpu 'zoom={front:2,overhead:2}'
#      'cameras=[front]' image_size=64 depth=true first_seed=0 backend=ray out=s3://bucket/demos
#      +task_options.start_posture=0.3 keep_arm_contact=true
defaults:
  - collect_demos_settings
  - _self_

episodes: 100         # successful episodes per task

hydra:
  run:
    dir: ${out}    # hydra's log of the run lands beside the stores
  output_subdir: null
  job:
    chdir: false
