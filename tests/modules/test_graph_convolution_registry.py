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
