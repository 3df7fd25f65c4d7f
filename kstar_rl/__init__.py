"""kstar_rl: KStar Diffuser for bimanual manipulation, built from TorchRL components."""

import os

# Headless offscreen rendering by default; MuJoCo reads this when it is first imported, so set
# MUJOCO_GL yourself (e.g. "osmesa" or "glfw") before importing mujoco to choose another.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
