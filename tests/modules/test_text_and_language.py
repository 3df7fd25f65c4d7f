"""Language: a tiny random CLIP through the real loading code; frozen, cached features."""

from __future__ import annotations

import json

import pytest
import torch
from transformers import CLIPTextConfig, CLIPTextModel

from kstar_rl.modules import KStarActor, KStarConfig, KStarDiffuser, KStarDiffuserLoss, TextEncoder
from kstar_rl.modules.example_batch import policy_batch

TEXT_DIM = 32


def byte_characters() -> list[str]:
    """The 256 printable stand-ins byte-level BPE uses for bytes (GPT-2's table)."""
    printable = [
        *range(ord("!"), ord("~") + 1),
        *range(ord("¡"), ord("¬") + 1),
        *range(ord("®"), ord("ÿ") + 1),
    ]
    extra = iter(range(256, 512))
    return [chr(b) if b in printable else chr(next(extra)) for b in range(256)]


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    """A randomly initialised CLIP text model and a byte-level tokenizer, saved to a folder."""
    folder = tmp_path_factory.mktemp("tiny-clip")
    characters = byte_characters()
    vocab = {c: i for i, c in enumerate(characters)}
    vocab.update({f"{c}</w>": len(characters) + i for i, c in enumerate(characters)})
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n")
    from transformers import CLIPTokenizer

    tokenizer = CLIPTokenizer(
        str(folder / "vocab.json"), str(folder / "merges.txt"), model_max_length=16
    )
    tokenizer.save_pretrained(folder)
    torch.manual_seed(0)
    config = CLIPTextConfig(
        vocab_size=len(vocab),
        hidden_size=TEXT_DIM,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        max_position_embeddings=16,
        eos_token_id=vocab["<|endoftext|>"],
        bos_token_id=vocab["<|startoftext|>"],
        pad_token_id=vocab["<|endoftext|>"],
    )
    CLIPTextModel(config).save_pretrained(folder)
    return str(folder)


def test_text_encoder_loads_encodes_and_caches(tiny_clip):
    encoder = TextEncoder.load(tiny_clip)
    features = encoder.encode(["Lift the ball.", "Push the box to the red area.", "Lift the ball."])
    assert features.shape == (3, TEXT_DIM)
    torch.testing.assert_close(features[0], features[2])
    assert not torch.allclose(features[0], features[1])
    assert len(encoder._cache) == 2
    assert not any(p.requires_grad for p in encoder.model.parameters())


def test_language_conditioned_policy(tiny_clip):
    config = KStarConfig.cpu(use_language=True, text_model=tiny_clip, text_dim=TEXT_DIM)
    model = KStarDiffuser(config, instruction="Lift the ball.")
    assert not any(name.startswith("text_encoder") for name, _ in model.named_parameters())
    batch = policy_batch()
    losses = KStarDiffuserLoss(model)(batch)
    (losses["loss_diffusion"] + losses["loss_kinematic"]).backward()
    assert model.fusion.films[0].project.weight.grad.abs().sum() > 0
    per_sample = batch.clone()
    per_sample["observation", "text_features"] = torch.randn(4, TEXT_DIM)
    assert KStarActor(model)(per_sample.select("observation"))["action"].shape == (4, 16)
    state = model.state_dict()
    assert "instruction_features" in state
    torch.testing.assert_close(
        state["instruction_features"], model.text_encoder.encode(["Lift the ball."])[0]
    )


def test_missing_model_and_missing_instruction_are_clear(tiny_clip, tmp_path):
    with pytest.raises(FileNotFoundError, match="no CLIP text model at"):
        TextEncoder.load(str(tmp_path / "nothing-here"))
    model = KStarDiffuser(
        KStarConfig.cpu(use_language=True, text_model=tiny_clip, text_dim=TEXT_DIM)
    )
    with pytest.raises(KeyError, match="no instruction was set"):
        KStarDiffuserLoss(model)(policy_batch())
    with pytest.raises(ValueError, match="text_dim is 512"):
        KStarDiffuser(KStarConfig.cpu(use_language=True, text_model=tiny_clip))
