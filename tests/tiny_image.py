"""The 16 px image observation the image-path tests record and train on."""

from kstar_rl.modules import KStarConfig, VisionConfig

TINY_IMAGE_SIZE = 16


def tiny_image_observation():
    """What the image_cpu policy observes (two RGB-D cameras), at 16 px."""
    vision = vars(KStarConfig.image_cpu().vision)
    return KStarConfig.image_cpu(
        vision=VisionConfig(**{**vision, "image_size": TINY_IMAGE_SIZE})
    ).observation
