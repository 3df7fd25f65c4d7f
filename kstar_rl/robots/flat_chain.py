"""`FlatChain`: forward kinematics of only the frames the library reads, in a few tensor ops.

pytorch-kinematics walks the whole tree (both arms, fingers, camera and site frames: ~40 frames
for the Panda pair) with ~30 Python-level tensor operations per level; at batch 1 that is ~1 ms
per call, more than the rest of the policy's condition (docs/performance.md). The library reads
only the arm joints' frames and the TCPs. Every fixed transform between two such frames (link
and joint offsets, fixed joints, finger joints held at zero) is folded into one constant, and
each kept frame's local transform is linear in ``sin q``, ``1 - cos q`` (revolute) or ``q``
(prismatic):

    L_f(q) = S_f @ J_f(q) = A0_f + sin(q) A1_f + (1 - cos q) A2_f + q A3_f

with ``S_f`` the folded constant and, for a unit axis ``k`` with cross-product matrix ``K``,
``A1 = S K``, ``A2 = S K^2`` (Rodrigues), ``A3 = S E_k`` (translation along ``k``). World
transforms follow by one batched 4x4 matmul per depth of the reduced tree (8 for a 7-joint arm
and its TCP, both arms in the same matmul). Gradients are plain autograd through those ops.
The constants are read from pytorch-kinematics' own compiled chain, so the geometry is the
same one the IK and the rest of the library use (tests/robots/test_flat_chain.py).
"""

from __future__ import annotations

import numpy as np
import torch

from kstar_rl.robots.kinematics_library import pk

REVOLUTE, PRISMATIC = 1, 2  # pytorch-kinematics' Joint.TYPES indices


def _cross_matrix(axis: torch.Tensor) -> torch.Tensor:
    x, y, z = axis.tolist()
    return axis.new_tensor([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class FlatChain:
    """World transforms ``[len(frames), B, 4, 4]`` of ``frames`` (pytorch-kinematics frame
    names) from the joint values ``[B, len(joints)]`` of ``joints`` (joint names). The chain's
    other joints are held at zero.

    Args:
        chain: the pytorch-kinematics chain (its dtype and device are used).
        joints: the joints the input drives, in input order.
        frames: the frames returned, in output order.
    """

    def __init__(self, chain: pk.Chain, joints: list[str], frames: list[str]):
        names = chain.get_joint_parameter_names()
        unknown = [j for j in joints if j not in names]
        if unknown:
            raise ValueError(f"the chain has no joints {unknown}")
        input_of_joint = {names.index(j): i for i, j in enumerate(joints)}
        parent = chain._direct_parent_idx.tolist()
        chain_joint = chain.joint_indices.tolist()
        joint_type = chain.joint_type_indices.tolist()
        static = chain._static_offsets
        wanted = chain.get_frame_indices(*frames).tolist()

        def driven(f: int) -> bool:
            return chain_joint[f] in input_of_joint

        kept: set[int] = set()
        for f in wanted:  # the wanted frames and every driven frame above them
            kept.add(f)
            g = parent[f]
            while g != -1:
                if driven(g):
                    kept.add(g)
                g = parent[g]
        # fold the undriven frames between a kept frame and its nearest kept ancestor
        folded, reduced_parent = {}, {}
        for f in kept:
            offset, g = static[f], parent[f]
            while g != -1 and g not in kept:
                offset = static[g] @ offset
                g = parent[g]
            folded[f], reduced_parent[f] = offset, g
        depth: dict[int, int] = {}

        def depth_of(f: int) -> int:
            if f not in depth:
                p = reduced_parent[f]
                depth[f] = 0 if p == -1 else depth_of(p) + 1
            return depth[f]

        order = sorted(kept, key=lambda f: (depth_of(f), f))
        position = {f: i for i, f in enumerate(order)}
        # (start, stop, parents): parents None for the roots, "previous" when they are the
        # previous level in order (a bimanual chain: no gather), else their positions (a list)
        self._levels: list[tuple[int, int, object]] = []
        for d in range(max(depth.values()) + 1):
            members = [f for f in order if depth[f] == d]
            start = position[members[0]]
            parents: object = None
            if d:
                above = [position[reduced_parent[f]] for f in members]
                previous_start, previous_stop, _ = self._levels[-1]
                parents = (
                    "previous"
                    if above == list(range(previous_start, previous_stop))
                    else above  # a list indexes torch and NumPy arrays alike
                )
            self._levels.append((start, start + len(members), parents))
        output = [position[f] for f in wanted]

        eye = torch.eye(4, dtype=static.dtype, device=static.device)
        a0, a1, a2, a3 = [], [], [], []
        input_index = []
        for f in order:
            s = folded[f]
            zero = torch.zeros_like(s)
            k1 = k2 = k3 = zero
            if driven(f):
                axis = chain.axes[chain_joint[f]]
                axis = axis / axis.norm()
                if joint_type[f] == REVOLUTE:
                    cross = eye.clone()
                    cross[:3, :3] = _cross_matrix(axis)
                    cross[3, 3] = 0.0
                    k1, k2 = s @ cross, s @ cross @ cross
                elif joint_type[f] == PRISMATIC:
                    shift = torch.zeros_like(s)
                    shift[:3, 3] = axis
                    k3 = s @ shift
                input_index.append(input_of_joint[chain_joint[f]])
            else:
                input_index.append(len(joints))  # the zero column appended to the input
            a0.append(s)
            a1.append(k1)
            a2.append(k2)
            a3.append(k3)
        a3_used = any(a.abs().sum() > 0 for a in a3)
        tables = {
            "a0": torch.stack(a0)[:, None],  # [K, 1, 4, 4]: broadcast over the batch
            "a1": torch.stack(a1)[:, None],
            "a2": torch.stack(a2)[:, None],
            "a3": torch.stack(a3)[:, None] if a3_used else None,
            "input_index": torch.tensor(input_index, device=static.device),
            "output": torch.tensor(output, device=static.device),
        }
        self._tables = {
            "torch": tables,  # the same constants for NumPy: small batches on the CPU, no grad
            # own copies, not views of the tensors' memory: a collector that moves the
            # policy's tensors into shared memory frees their old storage under a view
            "numpy": {k: None if v is None else v.cpu().numpy().copy() for k, v in tables.items()},
        }
        self.n_inputs = len(joints)

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        """``[B, n_inputs]`` -> ``[frames, B, 4, 4]`` world transforms (pytorch-kinematics'
        frame-major layout: each level's frames are one contiguous block for a batched
        matmul)."""
        return self._evaluate(
            q, torch, torch.zeros((q.shape[0], 1), dtype=q.dtype, device=q.device)
        )

    def numpy(self, q: np.ndarray) -> np.ndarray:
        """`__call__` in NumPy (the chain's dtype): for a few configurations without gradients,
        where each torch operation's fixed cost (~5-10 us here) outweighs its work."""
        q = np.asarray(q, dtype=self._tables["numpy"]["a0"].dtype)
        return self._evaluate(q, np, np.zeros((q.shape[0], 1), dtype=q.dtype))

    def _evaluate(self, q, xp, zero_column):
        """The chain on ``xp`` (torch or numpy) arrays: one algorithm for both libraries."""
        t = self._tables[xp.__name__]
        batch = q.shape[0]
        value = xp.concatenate([q, zero_column], 1).T[t["input_index"]][..., None, None]
        local = t["a0"] + xp.sin(value) * t["a1"] + (1 - xp.cos(value)) * t["a2"]
        if t["a3"] is not None:
            local = local + value * t["a3"]
        local = local.reshape(-1, 4, 4)  # [K * B, 4, 4]: level k is rows start*B:stop*B
        start, stop, _ = self._levels[0]
        done = [local[start * batch : stop * batch]]
        for start, stop, parents in self._levels[1:]:
            if isinstance(parents, str):
                above = done[-1]
            else:
                above = xp.concatenate(done).reshape(-1, batch, 4, 4)[parents].reshape(-1, 4, 4)
            done.append(above @ local[start * batch : stop * batch])
        return xp.concatenate(done).reshape(-1, batch, 4, 4)[t["output"]]
