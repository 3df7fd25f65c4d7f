"""A graph convolution registered from outside the package builds and trains in KStar."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch_geometric.nn import DenseGraphConv

from kstar_rl.modules import KStarConfig, KStarDiffuser, KStarDiffuserLoss
from kstar_rl.modules.example_batch import policy_batch
from kstar_rl.modules.graph_encoder import CONVOLUTIONS, register_graph_convolution


@pytest.fixture
def graph_conv():
    register_graph_convolution("graph_conv", lambda a, b: DenseGraphConv(a, b, aggr="mean"))
    yield "graph_conv"
    CONVOLUTIONS.pop("graph_conv")


def test_a_registered_convolution_is_used_and_gets_gradients(graph_conv):
    model = KStarDiffuser(KStarConfig.cpu(graph_encoder=graph_conv))
    convs = [m for m in model.modules() if isinstance(m, DenseGraphConv)]
    assert convs, "the registered convolution was not built"
    batch = policy_batch(batch=3, history=model.config.history, chunk=model.config.chunk)
    KStarDiffuserLoss(model)(batch)["loss_diffusion"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in convs[0].parameters())


def test_registration_refuses_bad_names_and_duplicates(graph_conv):
    with pytest.raises(ValueError, match="already registered"):
        register_graph_convolution("gcn", lambda a, b: nn.Linear(a, b))
    with pytest.raises(ValueError, match="identifier"):
        register_graph_convolution("not a name", lambda a, b: nn.Linear(a, b))
    with pytest.raises(ValueError, match="graph_encoder must be one of"):
        KStarConfig.cpu(graph_encoder="unregistered")


def test_gcn_layers_on_the_prenormalised_adjacency_equal_the_layers_own_pass():
    from torch_geometric.nn import DenseGCNConv

    from kstar_rl.modules.graph_encoder import GraphEncoder
    from kstar_rl.robots import RobotGraph, make_robot

    torch.manual_seed(0)
    graph = RobotGraph(make_robot("panda"), history=2)
    encoder = GraphEncoder(graph, "gcn", layers=3, hidden=32)
    nodes = torch.randn(5, graph.num_nodes, graph.feature_dim)
    x = nodes
    for conv in encoder.convs:
        assert type(conv) is DenseGCNConv
        x = encoder.act(conv(x, encoder.adjacency))
    expected = torch.cat([x.mean(1), x[:, -graph.nodes_per_step :].mean(1)], -1)
    torch.testing.assert_close(encoder(nodes), expected, rtol=1e-6, atol=1e-6)
    assert "gcn_adjacency" not in encoder.state_dict()  # checkpoints keep their keys
