# recipes/evaluate.py — a checkpoint on seeded episodes disjoint from the demonstrations
checkpoint: ???
task: null            # default: every task of the checkpoint's training stores, in turn
device: cpu           # where the policy runs: auto, cpu, cuda, cuda:N (envs step on the CPU)
task_options: {}      # the task's constructor arguments, e.g. +task_options.grasp_assist=true
episodes: 20
first_seed: 100000
steps: null           # sampling steps (default: the model's config)
sampler: null         # ddpm or ddim (default: the model's config)
n_execute: 1          # keyframes of each predicted chunk executed before sampling again
ensemble: null        # ACT's temporal ensembling weight k (e.g. 0.01): average every chunk's
                      # prediction for the keyframe (replans at each; n_execute 1)
backend: local        # local, or ray: the seeds sharded over Ray workers (docs/scaling.md)
address: null         # with backend=ray: a cluster (auto, ray://host:10001); null: RAY_ADDRESS or local
ik_posture: false     # seed the controller's IK with the joint head's predicted angles
video_episodes: 2
ema: true
workers: 1            # envs stepped in parallel (ParallelEnv workers or collector processes)
collector: sync       # sync: Collector over a ParallelEnv; multisync: MultiSyncCollector
progress: true
out_dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
imports: []           # modules that register tasks, robots or encoders (docs/extending.md)

hydra:
  run:
    dir: ${out_dir}
  output_subdir: hydra
  job:
    chdir: false
