"""`KStarActor`: the policy as a TensorDict module, from observation to env keyframe action.

Reads what the policy observes (``model.config.observation``: ``("observation", key)``, the
cameras' ``("observation", modality, camera)`` and, with language, ``("observation",
"text_features")``) with the keyframe history (``[*batch, T, ...]``: `KeyframeHistory`
in an env, `KeyframeWindow` on replay data), writes ``action`` (the next keyframe per arm:
position, (w, x, y, z) quaternion, gripper, unnormalised: what the env takes), the whole chunk
``action_chunk`` ``[*batch, m, 8 * arms]`` and, with the kinematic module,
``predicted_joint_pos`` ``[*batch, m, n_joints]`` (usable as the IK posture seed).

Sampling starts from Gaussian noise. Under ``set_exploration_type(DETERMINISTIC)`` (or
``MODE``) every row's noise comes from its own generator seeded with ``seed`` at every call, so
the same observation gives the same action, in a batch or alone: an evaluation over several
envs (`ParallelEnv` workers) samples what one env at a time would. Under ``RANDOM`` the noise
is fresh.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from kstar_rl.keys import ACTION, OBSERVATION
from kstar_rl.modules.kstar import KStarDiffuser

DETERMINISTIC_TYPES = (ExplorationType.DETERMINISTIC, ExplorationType.MODE)


class KStarActor(TensorDictModuleBase):
    """Args:
    model: the `KStarDiffuser` (or its EMA copy's ``module``).
    steps, sampler: inference steps and scheduler (default: the model's config).
    seed: the noise seed of deterministic sampling.
    posture_in_action: append the joint head's angles for the next keyframe to ``action``
        (NaN without the kinematic module), for envs wrapped in `IKPostureInAction`.
    """

    def __init__(
        self,
        model: KStarDiffuser,
        steps: int | None = None,
        sampler: str | None = None,
        seed: int = 0,
        posture_in_action: bool = False,
    ):
        super().__init__()
        self.model = model
        self.steps, self.sampler, self.seed = steps, sampler, seed
        self.posture_in_action = posture_in_action
        self.in_keys = model.observation.nested_keys()
        self.out_keys = [ACTION, "action_chunk"]
        if model.config.use_kinematics:
            self.out_keys.append("predicted_joint_pos")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        observation = tensordict.get(OBSERVATION)
        flat = observation.reshape(-1) if len(batch) else observation.unsqueeze(0)
        device = next(self.model.parameters()).device
        home = tensordict.device or torch.device("cpu")  # the actions go back where obs were
        flat = flat.to(device)
        generators = None
        if exploration_type() in DETERMINISTIC_TYPES:
            rows = flat.shape[0]
            generators = [torch.Generator(device).manual_seed(self.seed) for _ in range(rows)]
        chunk, joints = self.model.sample(flat, self.steps, self.sampler, generators)
        chunk = chunk.to(home).reshape(*batch, *chunk.shape[1:])
        joints = None if joints is None else joints.to(home)
        tensordict.set("action_chunk", chunk)
        action = chunk[..., 0, :]
        if joints is not None:
            joints = joints.reshape(*batch, *joints.shape[1:])
            tensordict.set("predicted_joint_pos", joints)
        if self.posture_in_action:
            n_joints = self.model.robot.n_joints
            posture = (
                joints[..., 0, :]
                if joints is not None
                else action.new_full((*batch, n_joints), float("nan"))
            )
            action = torch.cat([action, posture], dim=-1)
        tensordict.set(ACTION, action)
        return tensordict

    @property
    def action_dim(self) -> int:
        """Size of ``action``: the env keyframe, plus the posture with ``posture_in_action``."""
        extra = self.model.robot.n_joints if self.posture_in_action else 0
        return self.model.codec.env_dim + extra
