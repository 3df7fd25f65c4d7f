# recipes/lerobot.py — LeRobot-format datasets into and out of demonstration stores
direction: import     # import: dataset -> store; export: store -> dataset
dataset: ???          # the LeRobot dataset folder (meta/info.json inside)
store: ???            # the demonstration store (.zarr)
mapping: null         # a foreign dataset's layout: a preset (aloha: LeRobot's ALOHA datasets)
                      # or a YAML file (docs/data.md); null for a folder this recipe exported
cameras: null         # override the mapping's cameras: [top, ...] (observation.images.<name>)
image_size: null      # resize imported cameras to this square size (e.g. 64 for image_cpu)
task: null            # override the mapping's task name for the store
codec: libx264        # export: the video encoder (libsvtav1 is LeRobot's own default)
episodes_per_file: 100
overwrite: false      # export: replace an existing dataset folder
imports: []

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
