"""`KStarActor`: the policy as a TensorDict module, from observation to env keyframe action.

Reads what the policy observes (``model.config.observation``: ``("observation", key)``, the
cameras' ``("observation", modality, camera)`` and, with language, ``("observation",
"text_features")``) with the keyframe history (``[*batch, T, ...]``: `KeyframeHistory`
in an env, `KeyframeWindow` on replay data), writes ``action`` (the next keyframe per arm:
position, (w, x, y, z) quaternion, gripper, unnormalised: what the env takes), the whole chunk
``action_chunk`` ``[*batch, m, 8 * arms]`` and, with the kinematic module,
``predicted_joint_pos`` ``[*batch, m, n_joints]`` (usable as the IK posture seed).

With ``n_execute=k > 1`` the actor executes the first ``k`` keyframes of each predicted chunk
before it samples again (per env row; a row whose ``is_init`` entry is set, from TorchRL's
`InitTracker`, starts a new plan), so "predicting" a chunk and "executing" it can be told apart
in the chunk ablation; ``n_execute=1`` (default) replans at every keyframe.

With ``ensemble=k`` (ACT's temporal ensembling) the actor samples a chunk at every keyframe and
executes the weighted mean of every prediction made for this keyframe, by the chunks of this
and of the previous ``m - 1`` keyframes of the episode: weight ``exp(k * age)`` as ACT's
``exp(-k * i)`` with i = 0 the oldest (ACT's k: 0.01), quaternions sign-aligned to the newest
and renormalised, grippers averaged as ACT averages its gripper joints. The joint head's angles
(``predicted_joint_pos``, the posture) stay the newest chunk's.

A small batch on the CPU (``small_batch`` rows or fewer, an env or a few) samples on one
intra-op thread: its operations are too small to split, and two threads make them slower
(``threads`` overrides this; docs/performance.md).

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

from kstar_rl.devices import cpu_threads
from kstar_rl.keys import ACTION, ACTION_CHUNK, IS_INIT, OBSERVATION, PREDICTED_JOINT_POS
from kstar_rl.modules.kstar import KStarDiffuser

DETERMINISTIC_TYPES = (ExplorationType.DETERMINISTIC, ExplorationType.MODE)


class KStarActor(TensorDictModuleBase):
    """Args:
    model: the `KStarDiffuser` (or its EMA copy's ``module``).
    steps, sampler: inference steps and scheduler (default: the model's config).
    seed: the noise seed of deterministic sampling.
    posture_in_action: append the joint head's angles for the next keyframe to ``action``
        (NaN without the kinematic module), for envs wrapped in `IKPostureInAction`.
    n_execute: keyframes of a chunk executed before sampling again (1 to the chunk length).
    ensemble: temporal ensembling's weight k (None: off); replans every keyframe, so
        ``n_execute`` must be 1.
    threads: intra-op CPU threads while sampling (None: one for up to ``small_batch`` rows,
        torch's setting above that).
    compile: DDIM sampling through one `torch.compile`d graph of the whole keyframe call
        (the network, the chain and the decoding: `compiled_keyframes`), compiled on first
        use per batch shape and step count (about a minute on the 2-core CPU); the keyframe
        is then faster by what per-operation overhead cost (docs/performance.md).
    """

    small_batch = 8

    def __init__(
        self,
        model: KStarDiffuser,
        steps: int | None = None,
        sampler: str | None = None,
        seed: int = 0,
        posture_in_action: bool = False,
        n_execute: int = 1,
        ensemble: float | None = None,
        threads: int | None = None,
        compile: bool = False,
    ):
        super().__init__()
        self.compile = bool(compile)
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
        ):
            raise ValueError(f"threads must be a positive integer or None, got {threads!r}")
        self.threads = threads
        chunk = model.config.chunk
        if isinstance(n_execute, bool) or not isinstance(n_execute, int):
            raise ValueError(f"n_execute must be an integer, got {n_execute!r}")
        if not 1 <= n_execute <= chunk:
            raise ValueError(f"n_execute must be in 1..{chunk} (the chunk), got {n_execute}")
        if ensemble is not None:
            if (
                isinstance(ensemble, bool)
                or not isinstance(ensemble, (int, float))
                or not (0 <= ensemble < float("inf"))
            ):
                raise ValueError(f"ensemble must be a finite weight k >= 0, got {ensemble!r}")
            if n_execute != 1:
                raise ValueError(
                    f"ensemble replans at every keyframe: n_execute must be 1, got {n_execute}"
                )
        self.model = model
        self.steps, self.sampler, self.seed = steps, sampler, seed
        self.posture_in_action = posture_in_action
        self.n_execute = n_execute
        self.ensemble = None if ensemble is None else float(ensemble)
        self.reset_plans()
        tracks_episodes = n_execute > 1 or ensemble is not None
        self.in_keys = model.observation.nested_keys() + ([IS_INIT] if tracks_episodes else [])
        self.out_keys = [ACTION, ACTION_CHUNK]
        if model.config.use_kinematics:
            self.out_keys.append(PREDICTED_JOINT_POS)

    def reset_plans(self) -> None:
        """Forget the chunks being executed: every row samples at its next call."""
        self._chunk: torch.Tensor | None = None  # [rows, m, A] the plans being executed
        self._joints: torch.Tensor | None = None
        self._next = torch.zeros(0, dtype=torch.long)  # [rows] the keyframe each executes next
        self._past: torch.Tensor | None = None  # ensembling: [rows, m, m, A] chunks by age
        self._valid = torch.zeros(0, 0, dtype=torch.bool)  # [rows, m] which ages exist

    def _sample(self, flat: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        generators = None
        if exploration_type() in DETERMINISTIC_TYPES:
            device = flat.device
            generators = [torch.Generator(device).manual_seed(self.seed) for _ in range(len(flat))]
        threads = self.threads
        if threads is None and flat.device.type == "cpu" and len(flat) <= self.small_batch:
            threads = 1
        with cpu_threads(threads):
            extra = {"compiled": True} if self.compile else {}  # wrapped `sample`s keep working
            return self.model.sample(flat, self.steps, self.sampler, generators, **extra)

    def _episode_starts(self, tensordict: TensorDictBase, rows: int) -> torch.Tensor:
        if IS_INIT not in tensordict.keys():
            what = f"n_execute={self.n_execute}" if self.ensemble is None else "ensemble"
            raise KeyError(
                f"{what} needs {IS_INIT!r} to know where episodes start "
                "(append torchrl's InitTracker() to the env)"
            )
        return tensordict.get(IS_INIT).reshape(rows).cpu()

    def _ensembled(self, tensordict: TensorDictBase, chunk: torch.Tensor) -> torch.Tensor:
        """Keep ``chunk`` [rows, m, A] as age 0 of the plans; -> [rows, A] the weighted mean of
        every kept plan's prediction for this keyframe (module docstring)."""
        rows, m = chunk.shape[:2]
        started = self._episode_starts(tensordict, rows).to(chunk.device)
        if self._past is None or self._past.shape[0] != rows:
            self._past = chunk.new_zeros((rows, m, *chunk.shape[1:]))
            self._valid = torch.zeros(rows, m, dtype=torch.bool, device=chunk.device)
        self._past = torch.roll(self._past, 1, dims=1)
        self._valid = torch.roll(self._valid, 1, dims=1)
        self._past[:, 0], self._valid[:, 0] = chunk, True
        self._valid[started, 1:] = False
        ages = torch.arange(m, device=chunk.device)
        predictions = self._past[:, ages, ages]  # [rows, m ages, A]: each plan's for now
        weights = torch.exp(self.ensemble * ages.to(chunk.dtype)) * self._valid
        weights = (weights / weights.sum(1, keepdim=True)).unsqueeze(-1)
        per_arm = predictions.unflatten(-1, (-1, 8))  # position 3, quaternion 4, gripper 1
        quaternions = per_arm[..., 3:7]
        flip = (quaternions * quaternions[:, :1]).sum(-1, keepdim=True) < 0  # vs the newest
        aligned = torch.cat(
            [per_arm[..., :3], torch.where(flip, -quaternions, quaternions), per_arm[..., 7:]], -1
        )
        mean = (aligned.flatten(-2) * weights).sum(1).unflatten(-1, (-1, 8))
        quaternion = torch.nn.functional.normalize(mean[..., 3:7], dim=-1)
        return torch.cat([mean[..., :3], quaternion, mean[..., 7:]], dim=-1).flatten(-2)

    def _plan(self, tensordict: TensorDictBase, flat: TensorDictBase, home) -> torch.Tensor:
        """Sample new chunks for the rows that need one; -> [rows] keyframe index to execute."""
        rows = flat.shape[0]
        if self.n_execute == 1 or self._chunk is None or self._chunk.shape[0] != rows:
            if self.n_execute > 1:
                self._episode_starts(tensordict, rows)
            need = torch.ones(rows, dtype=torch.bool)
        else:
            need = self._episode_starts(tensordict, rows) | (self._next >= self.n_execute)
        if need.all():
            chunk, joints = self._sample(flat)
            self._chunk = chunk.to(home)
            self._joints = None if joints is None else joints.to(home)
            self._next = torch.zeros(rows, dtype=torch.long)
        elif need.any():
            index = need.nonzero().squeeze(-1)
            chunk, joints = self._sample(flat[index.to(flat.device)])
            # out of place: earlier calls' outputs hold the old plans (and `sample`'s are
            # inference tensors, which may not be written outside inference mode)
            self._chunk = self._chunk.index_put((index,), chunk.to(home))
            if joints is not None:
                self._joints = self._joints.index_put((index,), joints.to(home))
            self._next[index] = 0
        step = self._next.clone()
        self._next += 1
        return step

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        observation = tensordict.get(OBSERVATION)
        flat = observation.reshape(-1) if len(batch) else observation.unsqueeze(0)
        device = next(self.model.parameters()).device
        home = tensordict.device or torch.device("cpu")  # the actions go back where obs were
        step = self._plan(tensordict, flat.to(device), home)
        rows = torch.arange(len(step))
        chunk = self._chunk.reshape(*batch, *self._chunk.shape[1:])
        tensordict.set(ACTION_CHUNK, chunk)
        if self.ensemble is not None:
            action = self._ensembled(tensordict, self._chunk).reshape(*batch, -1)
        else:
            action = self._chunk[rows, step].reshape(*batch, -1)
        joints = self._joints
        if joints is not None:
            tensordict.set(PREDICTED_JOINT_POS, joints.reshape(*batch, *joints.shape[1:]))
        if self.posture_in_action:
            n_joints = self.model.robot.n_joints
            posture = (
                joints[rows, step].reshape(*batch, n_joints)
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
