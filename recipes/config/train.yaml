# recipes/train.py — offline training from demonstration stores (python recipes/train.py --help)
# A preset chooses the policy and its training values (kstar_rl/training/settings.py, PRESETS):
#   cpu        low-dim with object poses; 20k steps, batch 64, lr 2e-4, 500 warmup
#   image_cpu  front + overhead 64 px RGB-D, no object poses; 6k steps, batch 32, lr 3e-4
#   paper      six 256 px RGB-D+points cameras, language; Table D: 150k steps, batch 64,
#              AdamW lr 2e-4, weight decay 1e-6, cosine with 5k warmup
# Every null below takes the preset's value.
store: data/demos/lift_ball.zarr   # or a list of stores: multi-task training
policy: kstar          # kstar (KStar Diffuser) or dp (Diffusion Policy, the baseline)
preset: cpu
out_dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
steps: null
batch_size: null
lr: null
weight_decay: null
warmup_steps: null
ema_decay: null
grad_clip_norm: null  # clip the gradients' total norm (LeRobot's diffusion policy uses 10); null: off
seed: 0
device: auto          # auto (a GPU when there is one), cpu, cuda, cuda:N
precision: fp32       # fp32, or bf16 autocast
compile: false        # torch.compile the network's blocks
log_every: 50
checkpoint_every: 1000
eval_every: 0         # evaluate the EMA policy every so many steps (0: never)
eval_episodes: 10
eval_videos: 1        # episodes of each of those evaluations filmed (<out_dir>/eval/step<N>/)
validation_episodes: 0  # per store, the episodes of the highest seeds held out for a validation loss
grad_accumulation: 1  # micro-batches per update (effective batch: batch_size x this x ranks)
cache: true           # decompress the stores into memory; false: lazy reads (large or s3:// stores)
prefetch: 0           # with cache=false: batches sampled ahead by background threads
logger: csv           # csv, tensorboard, wandb (WANDB_MODE=offline works), mlflow: the extras of
                      # the same names; scalars and the evaluation videos go there
resume: null          # a checkpoint path, or "latest" (out_dir/latest.pt)
stop_after: null      # end this run after so many steps; resume=latest goes on
progress: true
action_source: command  # action labels: the keyframes the expert sent, or "measured" TCP poses
joint_target: label   # kinematic targets: the IK solution of each command (label) or the joints reached (measured)
anchor_last: false    # also train on each episode's last keyframe, holding it (tasks scored on a hold)
start_weight: 1.0     # draw windows anchored at an episode's start so many times as often (the first reach)
model: {}             # overrides of the preset's KStarConfig, e.g. +model.use_graph=false
                      # +model.history=0 +model.use_language=true +model.vision.shift=0
imports: []           # modules that register tasks, robots or encoders (docs/extending.md)

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
