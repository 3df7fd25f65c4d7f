"""A zoomed camera renders the centre crop of its own field: the same pixels as the middle of a
render at zoom times the resolution; the zoom travels from the policy's config to collection,
the store and evaluation, and a store recorded with another zoom is refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from kstar_rl.data import ZarrStorage
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.envs import BimanualEnv, CameraConfig
from kstar_rl.envs.cameras import CameraRig
from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.observation import ObservationMismatchError


def test_a_zoomed_render_is_the_centre_of_a_larger_render():
    env = BimanualEnv("lift_ball")
    env.reset(seed=0)
    camera = env.model.camera("overhead").id
    fovy = float(env.model.cam_fovy[camera])
    full = CameraRig(env.model, CameraConfig(("overhead",), 64, 64, True, True, True))
    zoomed = CameraRig(
        env.model, CameraConfig(("overhead",), 32, 32, True, True, True, {"overhead": 2})
    )
    big, small = full.render(env.data), zoomed.render(env.data)
    for modality in ("rgb", "depth", "points"):
        crop = big[modality]["overhead"][16:48, 16:48].astype(np.float64)
        np.testing.assert_allclose(small[modality]["overhead"], crop, atol=1e-5)
    assert float(env.model.cam_fovy[camera]) == fovy  # the model's own field, restored
    assert small["rgb"]["overhead"].std() > 0
    full.close(), zoomed.close(), env.close()


def test_zoom_is_checked_and_carried_from_config_to_store(tmp_path):
    with pytest.raises(ValueError, match="zoom factors must be >= 1"):
        CameraConfig(("overhead",), zoom={"overhead": 0.5})
    with pytest.raises(ValueError, match=r"zoom names camera\(s\) \['front'\] not among"):
        CameraConfig(("overhead",), zoom={"front": 2})
    vision = VisionConfig(cameras=("overhead",), image_size=16, zoom={"overhead": 2})
    assert vision.zoom == (("overhead", 2.0),)
    policy = KStarConfig.image_cpu(vision=vision)
    saved = json.loads(json.dumps(policy.to_dict()))  # as a checkpoint keeps it
    assert KStarConfig.from_dict(saved) == policy
    observation = policy.observation
    assert observation.camera_config().zoom == (("overhead", 2.0),)
    config = CollectionConfig.for_policy("lift_ball", 1, observation)
    store = str(tmp_path / "zoomed.zarr")
    collect(store, config)
    storage = ZarrStorage(store)
    assert storage.attributes["camera_zoom"] == {"overhead": 2.0}
    observation.check_store(storage)  # the policy that asked for it reads it
    plain = KStarConfig.image_cpu(vision=VisionConfig(cameras=("overhead",), image_size=16))
    with pytest.raises(ObservationMismatchError, match=r"zoom none; .* recorded with zoom"):
        plain.observation.check_store(storage)
    with pytest.raises(ValueError, match="recorded with camera zoom"):
        collect(store, CollectionConfig.for_policy("lift_ball", 2, plain.observation))


def test_image_coordinates_invert_the_rendered_points():
    env = BimanualEnv("lift_ball")
    env.reset(seed=1)
    rig = CameraRig(
        env.model, CameraConfig(("front", "overhead"), 24, 32, False, False, True, {"front": 2})
    )
    rendered = rig.render(env.data)["points"]
    h, w = 24, 32
    pixel = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), axis=-1)
    centres = pixel / np.array([w, h]) * 2 - 1  # each pixel centre, -1 to 1
    for name in ("front", "overhead"):
        near = rendered[name][..., 2] > -10  # pixels that hit geometry, not the far plane
        got = rig.image_coordinates(env.data, name, rendered[name][near])
        np.testing.assert_allclose(got, centres[near], atol=1e-4)
    with pytest.raises(ValueError, match="camera 'wrist' is not rendered by this rig"):
        rig.image_coordinates(env.data, "wrist", np.zeros(3))
    rig.close(), env.close()
