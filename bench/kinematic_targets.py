"""FK of the kinematic module's joint targets against the action labels, per task.

    python bench/kinematic_targets.py [--episodes 50] [--out /tmp/kinematic_targets]

Records ``episodes`` fresh expert demonstrations per task (seeds from 0, into ``--out``; an
existing store there is resumed) and prints, for both joint targets (`kstar_rl.data.windows`:
``measured`` joints reached at the keyframe, ``label`` the IK solution of the command), the
median worst-arm TCP position error of FK(target) against the commanded label and the shares of
keyframes above 5 mm and 5 cm (`kstar_rl.data.target_consistency`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.data.target_consistency import THRESHOLDS, target_errors
from kstar_rl.data.windows import JOINT_TARGETS

TASKS = ("lift_ball", "push_box", "pick_laptop", "handover_item_easy", "sweep_dustpan")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("/tmp/kinematic_targets"))
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = parser.parse_args()
    above = " | ".join(f"> {t * 1000:g} mm" for t in THRESHOLDS)
    print(f"| task | joint target | keyframes | median (cm) | {above} |")
    print("|---|---|---|---|" + "---|" * len(THRESHOLDS))
    for task in args.tasks:
        store = args.out / f"{task}.zarr"
        collect(str(store), CollectionConfig(task, args.episodes, workers=args.workers))
        for joint_target in JOINT_TARGETS:
            errors = target_errors(store, joint_target)
            shares = " | ".join(f"{100 * errors.share_above(t):.1f}%" for t in THRESHOLDS)
            print(
                f"| {task} | {joint_target} | {len(errors.errors)} | "
                f"{100 * errors.median:.2f} | {shares} |"
            )


if __name__ == "__main__":
    main()
