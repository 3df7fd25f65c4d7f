# recipes/evaluate.py — a checkpoint on seeded episodes disjoint from the demonstrations
# Every setting of the evaluation, its default and what it does: EvalSettings
# (kstar_rl/evaluation/settings.py), registered with the recipe's own keys (recipes/evaluate.py)
# as `evaluate_settings`; this file sets only what the recipe chooses beyond them.
# e.g. checkpoint=outputs/train/run1/final.pt episodes=100 workers=2 task=lift_ball
#      +task_options.grasp_assist=true backend=ray sampler=ddpm steps=100 n_execute=2
defaults:
  - evaluate_settings
  - _self_

device: cpu           # where the policy runs: auto, cpu, cuda, cuda:N (envs step on the CPU)
out_dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
