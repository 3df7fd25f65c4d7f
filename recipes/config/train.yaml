# recipes/train.py — offline training from a demonstration store (python recipes/train.py --help)
# Paper values (Table D): batch 64, AdamW lr 2e-4, weight decay 1e-6, cosine schedule with 5k
# warmup, 150k steps. The CPU preset below: 20k steps, 500 warmup; model = KStarConfig.cpu(...)
store: data/demos/lift_ball.zarr
out_dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
steps: 20000
batch_size: 64
lr: 2.0e-4
weight_decay: 1.0e-6
warmup_steps: 500
ema_decay: 0.999
seed: 0
log_every: 50
checkpoint_every: 1000
eval_every: 0         # evaluate the EMA policy every so many steps (0: never)
eval_episodes: 10
logger: csv
resume: null          # a checkpoint path, or "latest" (out_dir/latest.pt)
stop_after: null      # end this run after so many steps; resume=latest goes on
progress: true
action_source: command  # action labels: the keyframes the expert sent, or "measured" TCP poses
anchor_last: false    # also train on each episode's last keyframe, holding it (tasks scored on a hold)
model: {}             # KStarConfig.cpu() overrides, e.g. +model.use_graph=false +model.history=0

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
