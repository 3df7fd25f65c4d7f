"""Graph encoder H_G over the spatial-temporal robot graph: GCN (default), GAT or GraphSAGE.

torch_geometric's dense convolutions (`DenseGCNConv`, `DenseGATConv`, `DenseSAGEConv`) on the
static ``[T*N, T*N]`` adjacency: the graph is small (42 nodes) and the same for every sample,
so a dense batched matmul is simpler and faster on CPU than scattering over an edge list.
Node embeddings are mean-pooled over all nodes, and over the newest timestep's nodes, and
concatenated. `DenseGCNConv` layers run on the adjacency normalised once here (the layer
renormalises it at every call: 8 tensor ops per layer, most of a batch-1 graph pass); the
result is the layer's own (tests/modules/test_graph_convolution_registry.py).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import torch
from torch import nn

from kstar_rl.modules.dense_convolutions import DenseGATConv, DenseGCNConv, DenseSAGEConv
from kstar_rl.registries import add_factory
from kstar_rl.robots import RobotGraph

# name -> factory(in_features, out_features) of a dense graph convolution, called as
# conv(x [B, N, F], adjacency [N, N]) (torch_geometric's Dense*Conv signature)
CONVOLUTIONS: dict[str, Callable[[int, int], nn.Module]] = {
    "gcn": lambda a, b: DenseGCNConv(a, b),
    "gat": lambda a, b: DenseGATConv(a, b, heads=1),
    "sage": lambda a, b: DenseSAGEConv(a, b),
}


def register_graph_convolution(name: str, factory: Callable[[int, int], nn.Module]) -> None:
    """Make ``KStarConfig(graph_encoder=name)`` build its layers with ``factory(in, out)``."""
    add_factory(CONVOLUTIONS, "graph convolution", name, factory, "(in_features, out_features)")


class GraphEncoder(nn.Module):
    def __init__(self, graph: RobotGraph, kind: str = "gcn", layers: int = 4, hidden: int = 128):
        super().__init__()
        if kind not in CONVOLUTIONS:
            raise ValueError(f"graph encoder must be one of {sorted(CONVOLUTIONS)}, got {kind!r}")
        self.kind = kind
        self.num_nodes = graph.num_nodes
        self.nodes_per_step = graph.nodes_per_step
        self.feature_dim = graph.feature_dim
        # 0/1 adjacency without self loops: the dense convolutions add their own
        self.register_buffer("adjacency", graph.adjacency(normalized=False, self_loops=False))
        # DenseGCNConv's own normalisation, done once (not saved: it follows from the graph)
        looped = self.adjacency.clone()
        looped.fill_diagonal_(1)
        scale = looped.sum(-1).clamp(min=1).pow(-0.5)
        self.register_buffer(
            "gcn_adjacency", scale.unsqueeze(-1) * looped * scale.unsqueeze(-2), persistent=False
        )
        sizes = [graph.feature_dim] + [hidden] * layers
        self.convs = nn.ModuleList(CONVOLUTIONS[kind](a, b) for a, b in itertools.pairwise(sizes))
        self.act = nn.Mish()
        self.out_dim = 2 * hidden

    def forward(self, nodes: torch.Tensor) -> torch.Tensor:
        expected = (self.num_nodes, self.feature_dim)
        if nodes.shape[-2:] != expected:
            raise ValueError(
                f"graph nodes must be [B, {expected[0]}, {expected[1]}], got {tuple(nodes.shape)}"
            )
        x = nodes.float()
        adjacency = self.adjacency.expand(x.shape[0], -1, -1)
        for conv in self.convs:
            if type(conv) is DenseGCNConv and not conv.improved and conv.bias is not None:
                normalised = self.gcn_adjacency.expand(x.shape[0], -1, -1)
                x = torch.baddbmm(conv.bias, normalised, conv.lin(x))  # A X W + b in one op
            else:
                x = conv(x, adjacency)
            x = self.act(x)
        newest = x[:, -self.nodes_per_step :].mean(1)
        return torch.cat([x.mean(1), newest], -1)
