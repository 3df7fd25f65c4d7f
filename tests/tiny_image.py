"""The 16 px image observation the image-path tests record and train on."""

from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.training import TrainSettings

TINY_IMAGE_SIZE = 16


def tiny_image_observation():
    """What the image_cpu policy observes (two RGB-D cameras), at 16 px."""
    vision = vars(KStarConfig.image_cpu().vision)
    return KStarConfig.image_cpu(
        vision=VisionConfig(**{**vision, "image_size": TINY_IMAGE_SIZE})
    ).observation


def tiny_image_settings(store, out, model: dict, steps: int = 3, **kw) -> TrainSettings:
    """A few image_cpu training steps at batch 4 on the CPU, logged every step."""
    return TrainSettings(
        store=store,
        out_dir=str(out),
        preset="image_cpu",
        steps=steps,
        batch_size=4,
        warmup_steps=1,
        log_every=1,
        checkpoint_every=100,
        progress=False,
        device="cpu",
        model=model,
        **kw,
    )
