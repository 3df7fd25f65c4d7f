"""The KStar Diffuser policy: encoders, graph encoder, kinematic head, denoiser, actor, loss."""

from kstar_rl.modules.action_codec import ActionCodec
from kstar_rl.modules.actor import KStarActor
from kstar_rl.modules.config import KStarConfig, VisionConfig
from kstar_rl.modules.ema import make_ema
from kstar_rl.modules.graph_encoder import register_graph_convolution
from kstar_rl.modules.kstar import KStarDiffuser
from kstar_rl.modules.loss import KStarDiffuserLoss
from kstar_rl.modules.text import TextEncoder

__all__ = [
    "ActionCodec",
    "KStarActor",
    "KStarConfig",
    "KStarDiffuser",
    "KStarDiffuserLoss",
    "TextEncoder",
    "VisionConfig",
    "make_ema",
    "register_graph_convolution",
]
