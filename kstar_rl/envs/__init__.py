"""Bimanual MuJoCo manipulation tasks, their keyframe controller, experts and TorchRL factory.

Importing this package registers every task with gymnasium (``kstar_rl/LiftBall-v0``, ...).
"""

from kstar_rl.envs.cameras import CameraConfig
from kstar_rl.envs.controller import ControllerConfig, KeyframeController
from kstar_rl.envs.env import BimanualEnv
from kstar_rl.envs.ik_posture import IKPostureInAction
from kstar_rl.envs.registration import (
    env_id,
    make_gym_env,
    register_all,
    register_scene,
    register_task,
)
from kstar_rl.envs.task import Task, TaskFrame
from kstar_rl.envs.tasks import TASKS, make_task
from kstar_rl.envs.torchrl_env import make_torchrl_env

register_all()

__all__ = [
    "TASKS",
    "BimanualEnv",
    "CameraConfig",
    "ControllerConfig",
    "IKPostureInAction",
    "KeyframeController",
    "Task",
    "TaskFrame",
    "env_id",
    "make_gym_env",
    "make_task",
    "make_torchrl_env",
    "register_all",
    "register_scene",
    "register_task",
]
