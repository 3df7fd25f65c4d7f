"""kstar_rl: KStar Diffuser for bimanual manipulation, built from TorchRL components."""

__version__ = "0.1.0"
