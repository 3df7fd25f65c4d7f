"""pytorch-kinematics as the library imports it: without matplotlib.

pytorch-kinematics' IK module imports ``matplotlib.pyplot`` for its convergence plots, about a
second of every evaluation worker's start; the library solves IK with PlaCo and never calls it.
So matplotlib stands in deferred while pytorch-kinematics loads (`kstar_rl.lean_imports`): a
process that imported matplotlib before keeps it, and it imports normally afterwards. Every
module of the library imports pytorch-kinematics from here, so whichever loads first loads it
lean.
"""

from __future__ import annotations

from kstar_rl.lean_imports import deferred

with deferred("matplotlib"):
    import pytorch_kinematics as pk

__all__ = ["pk"]
