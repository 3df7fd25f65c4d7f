# recipes/reproduce.py — the paper's experiments at CPU scale (see the recipe's docstring)
suite: main            # main, state, demos, chunk, history, lambda, components, all
preset: cpu            # cpu (low-dim + object poses) or image_cpu (2 x 64 px RGB-D, no poses)
variants: null         # a subset of the suite's variants, e.g. [dp_ee]; null: all
tasks: [lift_ball, push_box, handover_item_easy, pick_laptop, sweep_dustpan]
seeds: [0, 1, 2]
demos: 100
steps: 3000
batch_size: 64
episodes: 20
keptback_seed: null    # also evaluate every cell on `episodes` seeds from this one (e.g. 200000),
                       # into <cell>/keptback: seeds nobody looked at while choosing settings
store_from_other_code: false  # train on a store found by name that other code collected
finished_only: false   # tabulate the finished cells, list the others as not run; nothing trains
eval_every: 1000       # success vs training step (the supplement's Figure C)
eval_episodes: 10
eval_videos: 0         # episodes of each training-time evaluation filmed (a table's runs: none)
workers: 2
joint_target: label    # the kinematic targets: IK of each command (label) or joints reached (measured)
anchor_last: false     # train on each demo's final state too (TrainSettings.anchor_last)
start_weight: 1.0      # draw episode-start windows so many times as often (TrainSettings.start_weight)
task_options: {}       # every task's options for demonstrations and evaluations alike, e.g.
                       # +task_options.start_posture=0.3 (varied starts); a store of their own
model: {}              # KStarConfig overrides for every cell (the variant's own win), e.g.
                       # +model.vision.encoder=keypoints; part of what a reused cell must match
progress: false
data_dir: data/demos
out_dir: outputs/reproduce
imports: []           # modules that register tasks, robots or encoders (docs/extending.md)

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
