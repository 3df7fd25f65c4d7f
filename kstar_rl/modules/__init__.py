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
    "load_policy",
    "make_ema",
    "register_graph_convolution",
]


def __getattr__(name: str):
    """``load_policy`` (a checkpoint, a pretrained folder or a Hub id -> `KStarDiffuser`) lives
    in `kstar_rl.checkpoints`, which builds on this package; it is looked up on first use."""
    if name == "load_policy":
        from kstar_rl.checkpoints import load_policy

        return load_policy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
