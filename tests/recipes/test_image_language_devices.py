"""The paper's path at tiny scale: cameras collected -> an image policy (no object poses) trained
with language -> evaluated in closed loop through a TorchRL collector; two tasks in one policy;
stores that lack what the policy observes; checkpoints across device settings."""

from __future__ import annotations

import json

import pytest
import torch
from tiny_clip import TEXT_DIM
from tiny_image import tiny_image_observation, tiny_image_settings

from kstar_rl.checkpoints import load_checkpoint, load_policy
from kstar_rl.data import ZarrStorage, keyframe_replay_buffer
from kstar_rl.data.collection import CollectionConfig, collect
from kstar_rl.devices import resolve_device
from kstar_rl.envs.tasks import make_task
from kstar_rl.evaluation import evaluate
from kstar_rl.modules import KStarConfig, VisionConfig
from kstar_rl.observation import ObservationMismatchError
from kstar_rl.training import TrainSettings, train

SIZE = 16
TINY_VISION = dict(image_size=SIZE, patch_size=8, hidden=16, layers=1, heads=2, mlp=32, shift=2)
TINY = {
    "denoiser_hidden": 64,
    "state_hidden": 32,
    "fusion_hidden": 64,
    "graph_hidden": 16,
    "joint_head_hidden": 64,
    "vision": TINY_VISION,
}
OBSERVED = KStarConfig.image_cpu(vision=VisionConfig(**{
    **vars(KStarConfig.image_cpu().vision), **TINY_VISION
})).observation  # fmt: skip


@pytest.fixture(scope="module")
def stores(tmp_path_factory, image_lift_ball_store):
    """Two lift_ball demonstrations (shared with other tests) and one of push_box (its
    episodes are twice as long), recorded as the policy observes."""
    push_box = str(tmp_path_factory.mktemp("image-demos") / "push_box.zarr")
    collect(push_box, CollectionConfig.for_policy("push_box", 1, OBSERVED))
    assert tiny_image_observation() == OBSERVED  # the shared store records what this reads
    return {"lift_ball": image_lift_ball_store, "push_box": push_box}


def settings(store, out, tiny_clip, steps=3, **kw):
    language = {"use_language": True, "text_model": tiny_clip, "text_dim": TEXT_DIM}
    return tiny_image_settings(store, out, {**TINY, **language}, steps, **kw)


def test_collection_records_what_the_policy_observes(stores):
    storage = ZarrStorage(stores["lift_ball"])
    for camera in OBSERVED.cameras:
        assert storage.frame_shape(("rgb", camera)) == (SIZE, SIZE, 3)
        assert storage.frame_shape(("depth", camera)) == (SIZE, SIZE)
    assert ("points", "front") not in storage.keys
    paper = CollectionConfig.for_policy("lift_ball", 1, KStarConfig.paper().observation)
    assert paper.points and paper.depth and len(paper.cameras) == 6 and paper.image_size == 256


def test_image_policy_with_language_trains_and_evaluates_in_closed_loop(
    stores, tiny_clip, tmp_path
):
    result = train(settings(stores["lift_ball"], tmp_path / "run", tiny_clip))
    state = load_checkpoint(result["checkpoint"])
    config = json.loads(state["config"])
    assert config["observation_mode"] == "image" and not config["object_poses"]
    instruction = make_task("lift_ball").instruction
    assert list(json.loads(state["instructions"])) == [instruction]
    model = load_policy(result["checkpoint"])
    assert model.text_encoder is None  # evaluation reads the checkpoint's cached feature
    seen = []
    model.vision.register_forward_hook(lambda m, args, out: seen.append(args[0]))
    texts = []
    model.fusion.register_forward_hook(lambda m, args, out: texts.append(args[1]))
    report = evaluate(model, "lift_ball", episodes=1, video_episodes=0)
    summary = report.summary()
    assert summary["episodes"] == 1 and summary["errors"] == 0
    assert summary["mean_keyframe_steps"] >= 1 and "ik_failure_rate" in summary
    assert len(seen) >= summary["mean_keyframe_steps"]  # an image batch every keyframe step
    for camera in OBSERVED.cameras:
        assert (
            seen[0][camera].shape[-3:] == (SIZE, SIZE, 3) and seen[0][camera].dtype == torch.uint8
        )
        assert seen[0][camera].float().std() > 0  # rendered frames, not blanks
    torch.testing.assert_close(texts[0][0], model.instruction_feature(instruction))


def test_two_tasks_train_as_one_policy_and_evaluate_per_task(stores, tiny_clip, tmp_path):
    both = [stores["lift_ball"], stores["push_box"]]
    result = train(settings(both, tmp_path / "two", tiny_clip, steps=2))
    assert len(result["episodes"]) == 2  # per store
    model = load_policy(result["checkpoint"])
    features = {t: model.instruction_feature(make_task(t).instruction) for t in stores}
    assert not torch.allclose(features["lift_ball"], features["push_box"])
    # the instruction is a real input: the same observation conditions differently
    batch = keyframe_replay_buffer(stores["lift_ball"], batch_size=2).sample()
    observation = batch["observation"]
    conditions = []
    for task in stores:
        observation["text_features"] = features[task].expand(2, -1)
        conditions.append(model.condition(observation).features)
    assert not torch.allclose(conditions[0], conditions[1])
    for task in stores:
        report = evaluate(model, task, episodes=1, video_episodes=0)
        assert report.summary()["errors"] == 0


def test_a_store_without_what_the_policy_observes_fails_before_training(
    stores, tiny_clip, tmp_path
):
    wide = settings(stores["lift_ball"], tmp_path / "a", tiny_clip)
    wide.model = {**wide.model, "vision": {**TINY_VISION, "cameras": ["front", "left_wrist"]}}
    with pytest.raises(ObservationMismatchError, match=r"'rgb', 'left_wrist'.*no 'rgb'"):
        train(wide)
    bigger = settings(stores["lift_ball"], tmp_path / "b", tiny_clip)
    bigger.model = {**bigger.model, "vision": {**TINY_VISION, "image_size": 32}}
    with pytest.raises(ObservationMismatchError, match=r"at \[32, 32, 3\].*at \[16, 16, 3\]"):
        train(bigger)
    points = settings(stores["lift_ball"], tmp_path / "c", tiny_clip)
    points.model = {**points.model, "vision": {**TINY_VISION, "use_points": True}}
    with pytest.raises(ObservationMismatchError, match="'points', 'front'"):
        train(points)
    assert not any((tmp_path / d / "latest.pt").exists() for d in "abc")


def test_checkpoints_load_on_any_device_setting(stores, tiny_clip, tmp_path):
    result = train(settings(stores["lift_ball"], tmp_path / "bf16", tiny_clip, precision="bf16"))
    assert all(torch.isfinite(torch.tensor(v)) for _, v in result["losses"])
    state = load_checkpoint(result["checkpoint"])
    assert all(t.device.type == "cpu" for t in state["model"].values())
    on_cpu = load_policy(result["checkpoint"], device="cpu")
    anywhere = load_policy(result["checkpoint"], device="auto")
    assert next(anywhere.parameters()).device == resolve_device("auto")
    for key, value in on_cpu.state_dict().items():
        torch.testing.assert_close(anywhere.state_dict()[key].cpu(), value, msg=key)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")
    with pytest.raises(ValueError, match="device must be"):
        resolve_device("tpu")


def test_bad_training_settings_are_refused_before_anything_runs(stores, tmp_path):
    for change, message in (
        ({"steps": -5}, "steps must be an integer >= 1"),
        ({"batch_size": 0}, "batch_size must be an integer >= 1"),
        ({"lr": "abc"}, "lr must be a number"),
        ({"preset": "huge"}, "preset must be one of"),
        ({"precision": "fp8"}, "precision must be one of"),
        ({"seed": "a"}, "seed must be an integer >= 0, got 'a'"),
        ({"device": "tpu"}, "device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got 'tpu'"),
        ({"logger": "wandbx"}, "logger must be one of"),
        ({"action_source": "x"}, "action_source must be one of"),
        ({"resume": 5}, "resume must be a checkpoint path"),
        ({"grad_clip_norm": 0}, "grad_clip_norm must be a number > 0 or null, got 0"),
        ({"start_weight": 0}, "start_weight must be a number > 0, got 0"),
        ({"model": {"use_grph": False}}, r"model overrides \['use_grph'\] are not KStarConfig"),
        ({"model": {"history": -1}}, "history must be >= 0"),
    ):
        with pytest.raises(ValueError, match=message):
            TrainSettings(store=stores["lift_ball"], out_dir=str(tmp_path), **change)


@pytest.mark.slow
def test_compiled_blocks_train_and_keep_the_checkpoint_keys(
    stores, tiny_clip, tmp_path, monkeypatch
):
    """``compile=True`` (inductor on this CPU) trains the same function, and its checkpoint
    loads into an eager policy: the compiled blocks keep their parameter names."""
    # inductor draws its own random numbers unless told to use eager's: with the same draws
    # (shift augmentation, dropout) the first loss must match the eager one
    monkeypatch.setattr(torch._inductor.config, "fallback_random", True)
    eager = train(settings(stores["lift_ball"], tmp_path / "eager", tiny_clip, steps=2))
    compiled = train(
        settings(stores["lift_ball"], tmp_path / "comp", tiny_clip, steps=2, compile=True)
    )
    a, b = load_checkpoint(eager["checkpoint"]), load_checkpoint(compiled["checkpoint"])
    assert a["model"].keys() == b["model"].keys()
    assert all(torch.isfinite(torch.tensor(v)) for _, v in compiled["losses"])
    torch.testing.assert_close(
        torch.tensor(compiled["losses"][0][1]),
        torch.tensor(eager["losses"][0][1]),
        rtol=1e-3,
        atol=1e-4,
    )
    load_policy(compiled["checkpoint"])
