"""Which camera zoom keeps a task's objects in view, and how many pixels they span.

    python bench/zoom_fit.py [--tasks lift_ball handover_item_easy ...] [--seeds 300]
        [--zoom 1 2 3] [--size 64]

For each task, camera of the image preset and zoom factor, over reset seeds 0..N-1: how far
from the image centre the objects' centres land (the largest |normalised coordinate| over the
seeds and objects: below 1 the centre is in view, 0.5 is halfway to the border), and how many
pixels the smallest object spans at the preset's image size (the smaller side of its projected
bounding box, median over seeds), and how far the objects' centres move in the image from seed
to seed (the standard deviation over seeds of a centre's pixel position, root mean square over
the two axes, the most-moving object), to set beside the training's random-shift augmentation
(a shift of up to k pixels each way has a standard deviation of sqrt(((2k + 1)^2 - 1) / 12)
pixels: 2.6 for the preset's k = 4). Geometry only (the poses at reset, projected by
`CameraRig.image_coordinates`), nothing rendered and no policy involved: a zoom can be chosen
from it before any training (docs/results/image.md, the keypoint-encoder table's zoom rule).
"""

from __future__ import annotations

import argparse
import itertools
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from kstar_rl.envs import BimanualEnv, CameraConfig
from kstar_rl.envs.cameras import CameraRig
from kstar_rl.modules import KStarConfig

PANDA_TASKS = ("lift_ball", "push_box", "handover_item_easy", "pick_laptop", "sweep_dustpan")
CORNERS = np.array(list(itertools.product((-1, 1), repeat=3)), dtype=np.float64)


def object_corners(env: BimanualEnv, body: int) -> np.ndarray:
    """[n_geoms * 8, 3] world corners of the body's geoms' bounding boxes."""
    model, data = env.model, env.data
    corners = []
    for geom in np.flatnonzero(model.geom_bodyid == body):
        centre, half = model.geom_aabb[geom, :3], model.geom_aabb[geom, 3:]
        local = centre + CORNERS * half
        corners.append(local @ data.geom_xmat[geom].reshape(3, 3).T + data.geom_xpos[geom])
    return np.concatenate(corners)


def fit(task: str, seeds: int, zooms: list[float], size: int) -> list[str]:
    """Table rows for one task: per camera and zoom, the objects' reach and smallest span."""
    cameras = KStarConfig.image_cpu().vision.cameras
    env = BimanualEnv(task)
    rigs = {
        zoom: CameraRig(env.model, CameraConfig(cameras, size, size, True, False, False,
                                                {name: zoom for name in cameras}))
        for zoom in zooms
    }  # fmt: skip
    bodies = [env.model.body(name).id for name in env.task.object_bodies]
    reach = {(c, z): 0.0 for c in cameras for z in zooms}
    spans = {(c, z): [] for c in cameras for z in zooms}
    positions = {(c, z): [] for c in cameras for z in zooms}
    for seed in range(seeds):
        env.reset(seed=seed)
        for camera, zoom in itertools.product(cameras, zooms):
            rig = rigs[zoom]
            centres = rig.image_coordinates(env.data, camera, env.data.xpos[bodies])
            reach[camera, zoom] = max(reach[camera, zoom], float(np.abs(centres).max()))
            positions[camera, zoom].append(centres * size / 2)
            smallest = min(
                float(np.ptp(rig.image_coordinates(env.data, camera, object_corners(env, b)),
                             axis=0).min())
                for b in bodies
            )  # fmt: skip
            spans[camera, zoom].append(smallest * size / 2)
    for rig in rigs.values():
        rig.close()
    env.close()
    return [
        f"| {task} | {camera} | {zoom:g} | {reach[camera, zoom]:.2f} | "
        f"{'yes' if reach[camera, zoom] < 1 else 'no'} | {np.median(spans[camera, zoom]):.1f} | "
        f"{centre_spread(positions[camera, zoom]):.1f} |"
        for camera in cameras
        for zoom in zooms
    ]


def centre_spread(positions: list[np.ndarray]) -> float:
    """Pixels: the most-moving object's centre, its standard deviation over seeds (RMS of the
    two axes)."""
    per_object = np.stack(positions).std(axis=0)  # [objects, 2]
    return float(np.sqrt((per_object**2).mean(axis=1)).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(PANDA_TASKS))
    parser.add_argument("--seeds", type=int, default=300)
    parser.add_argument("--zoom", type=float, nargs="+", default=[1.0, 2.0, 3.0])
    parser.add_argument("--size", type=int, default=KStarConfig.image_cpu().vision.image_size)
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    print(f"reset seeds 0-{args.seeds - 1}, {args.size} px views\n")
    print("| task | camera | zoom | objects' centres, max abs coordinate | every centre in view "
          "| smallest object span, median px | centre spread over seeds, px |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for task in args.tasks:
        print("\n".join(fit(task, args.seeds, args.zoom, args.size)), flush=True)


if __name__ == "__main__":
    main()
