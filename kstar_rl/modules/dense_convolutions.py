"""torch_geometric's dense graph convolutions, imported without transformers.

``import torch_geometric`` runs its dataset and LLM modules, whose only use of transformers at
import time is two type names in ``try: from transformers import ... except ImportError``;
importing transformers for them cost about 2 s of ``import kstar_rl.evaluation`` (every
spawned or Ray evaluation worker pays it, and a low-dim policy never calls transformers).
Those two imports are made to fail while torch_geometric loads (`kstar_rl.lean_imports.without`),
so its fallbacks stand in; a process that imported transformers before keeps it, and
transformers imports normally afterwards (tests/test_light_imports.py).
"""

from __future__ import annotations

from kstar_rl.lean_imports import without

with without("transformers"):
    from torch_geometric.nn import DenseGATConv, DenseGCNConv, DenseSAGEConv

__all__ = ["DenseGATConv", "DenseGCNConv", "DenseSAGEConv"]
