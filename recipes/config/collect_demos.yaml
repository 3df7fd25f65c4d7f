# recipes/collect_demos.py — scripted-expert demonstrations into Zarr stores, one per task
tasks: [lift_ball, push_box, handover_item_easy, pick_laptop, sweep_dustpan,
        aloha_handover_item_easy, aloha_lift_plate]
episodes: 100         # successful episodes per task
out: data/demos       # each task goes to <out>/<task>.zarr
workers: 1            # rollout processes (or Ray actors)
backend: local        # local processes, or ray: Ray actors on the cluster at address
address: null         # with backend=ray: auto, ray://head:10001; null: RAY_ADDRESS or a local Ray
first_seed: 0         # seeds are tried upward from here (evaluation uses 100000+)
preset: null          # cpu, image_cpu or paper: record what that policy observes (the
                      # four settings below are then ignored)
cameras: []           # e.g. [front, overhead]; none: low-dim observations only
image_size: 128
depth: false          # metric depth images
points: false         # world-frame point images (the vision encoder's point channels)
zoom: null            # {camera: factor}: that camera's centre crop of 1/factor of its field
                      # (with a preset too), e.g. 'zoom={front:2,overhead:2}' or +zoom.overhead=2
progress: true
keep_arm_contact: false  # an expert episode whose arms touched is refused like a failure
imports: []           # modules that register tasks, robots or encoders (docs/extending.md)

hydra:
  run:
    dir: ${out}    # hydra's log of the run lands beside the stores
  output_subdir: null
  job:
    chdir: false
