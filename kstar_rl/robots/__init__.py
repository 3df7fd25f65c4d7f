"""Bimanual robots: descriptions, forward kinematics, the robot graph and PlaCo IK."""

from kstar_rl.robots.assets import MissingRobotAssetsError
from kstar_rl.robots.constants import ARMS, BasePose
from kstar_rl.robots.description import Arm, BimanualRobot
from kstar_rl.robots.graph import RobotGraph
from kstar_rl.robots.ik import BimanualIK, IKConfig, IKResult
from kstar_rl.robots.kinematics import FKResult, Kinematics
from kstar_rl.robots.registry import ROBOTS, make_robot, register_robot

__all__ = [
    "ARMS",
    "ROBOTS",
    "Arm",
    "BasePose",
    "BimanualIK",
    "BimanualRobot",
    "FKResult",
    "IKConfig",
    "IKResult",
    "Kinematics",
    "MissingRobotAssetsError",
    "RobotGraph",
    "make_robot",
    "register_robot",
]
