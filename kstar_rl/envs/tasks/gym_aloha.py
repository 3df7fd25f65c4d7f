"""gym-aloha's two bimanual tasks, as task names of the library: ``aloha_transfer_cube``
(``gym_aloha/AlohaTransferCube-v0``) and ``aloha_insertion`` (``gym_aloha/AlohaInsertion-v0``).

These tasks build nothing: their scene, reset (object placement from the seed), physics, reward
and success rule are gym-aloha's own, run by `GymAlohaEnv`. What the library needs of a task
beside that — its name, instruction, robot, the bodies whose poses form ``object_state`` and a
keyframe limit — is declared here. Success is gym-aloha's: the episode reaches the task's
maximum reward (4).
"""

from __future__ import annotations

from typing import ClassVar

from kstar_rl.envs.task import Task


class GymAlohaTask(Task):
    """A task whose env is gym-aloha's (see the module docstring).

    Attributes:
        gym_id: gym-aloha's gymnasium id.
    """

    robot = "aloha"
    gym_id: ClassVar[str]
    entry_point = "kstar_rl.envs.gym_aloha_env:GymAlohaEnv"
    # gym-aloha's own limit of 300 control steps ends an episode long before 25 keyframes
    max_keyframe_steps = 25

    def build(self, spec, scene):
        raise NotImplementedError(f"{self.name}: gym-aloha builds the scene ({self.gym_id})")

    def place(self, model, data, rng):
        raise NotImplementedError(f"{self.name}: gym-aloha places the objects ({self.gym_id})")

    def success(self, model, data):
        raise NotImplementedError(
            f"{self.name}: success is gym-aloha's reward reaching 4, read by GymAlohaEnv"
        )


class AlohaTransferCube(GymAlohaTask):
    """The right arm picks up a red cube and hands it to the left arm (ACT's sim task)."""

    name = "aloha_transfer_cube"
    instruction = "Transfer the cube from the right gripper to the left gripper."
    gym_id = "gym_aloha/AlohaTransferCube-v0"
    object_bodies = ("box",)
    # gym-aloha's sample_box_pose: x in [0, 0.2], y in [0.4, 0.6]
    origin_low = (0.0, 0.4)
    origin_high = (0.2, 0.6)


class AlohaInsertion(GymAlohaTask):
    """The left arm picks up a socket, the right a peg, and the peg goes into the socket."""

    name = "aloha_insertion"
    instruction = "Insert the peg into the socket."
    gym_id = "gym_aloha/AlohaInsertion-v0"
    object_bodies = ("peg", "socket")
    # gym-aloha's sample_insertion_pose: peg x in [0.1, 0.2], socket x in [-0.2, -0.1]
    origin_low = (-0.2, 0.4)
    origin_high = (0.2, 0.6)
