"""`DDIMUpdate` against diffusers' `DDIMScheduler.step`: the same chain, to the bit."""

import pytest
import torch
from diffusers.utils.torch_utils import randn_tensor

from kstar_rl.modules.diffusion import ChunkDiffusion, DDIMUpdate, ddim_chain
from kstar_rl.modules.kstar import keyframes_from_inputs


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
@pytest.mark.parametrize("steps", [1, 4, 10, 100])
def test_ddim_update_is_the_schedulers_step(prediction_type, steps):
    diffusion = ChunkDiffusion(100, "squaredcos_cap_v2", prediction_type)
    scheduler = diffusion.sampler("ddim", steps)
    update = DDIMUpdate(scheduler)
    generator = torch.Generator().manual_seed(steps)
    ours = theirs = torch.randn(3, 2, 20, generator=generator)
    for k, t in enumerate(scheduler.timesteps):
        output = 1.5 * torch.randn(3, 2, 20, generator=generator)  # some beyond the clip
        ours = update(output, k, ours)
        theirs = scheduler.step(output, t, theirs, eta=0.0).prev_sample
        assert torch.equal(ours, theirs), f"step {k} of {steps}"


def test_ddim_update_refuses_what_it_does_not_cover():
    scheduler = ChunkDiffusion(100, prediction_type="epsilon").sampler("ddim", 10)
    scheduler.register_to_config(prediction_type="v_prediction")
    refused = (
        r"^DDIMUpdate covers clipping and the epsilon / sample predictions, got "
        r"thresholding=False, prediction_type='v_prediction'$"
    )
    with pytest.raises(ValueError, match=refused):
        DDIMUpdate(scheduler)
    scheduler.register_to_config(prediction_type="epsilon", thresholding=True)
    with pytest.raises(ValueError, match="got thresholding=True, prediction_type='epsilon'"):
        DDIMUpdate(scheduler)


def test_without_clipping_the_update_leaves_predictions_and_the_chain_clamps_its_end():
    """A scheduler that does not clip gives an update with no clip; the chain still ends
    clamped to [-1, 1], the action range (what the clipped predictions give anyway)."""
    scheduler = ChunkDiffusion(100, prediction_type="sample").sampler("ddim", 4)
    scheduler.register_to_config(clip_sample=False)
    update = DDIMUpdate(scheduler)
    assert update.clip is None
    far = torch.full((1, 2, 20), 3.0)
    assert torch.equal(update(far, 3, torch.zeros(1, 2, 20)), far)  # the last step: the output
    chained = ddim_chain(lambda x, k: torch.full_like(x, 3.0), torch.zeros(1, 2, 20),
                         update.table(), False, None)  # fmt: skip
    assert torch.equal(chained, torch.ones(1, 2, 20))
    low = ddim_chain(lambda x, k: torch.full_like(x, -3.0), torch.zeros(1, 2, 20),
                     update.table(), False, None)  # fmt: skip
    assert torch.equal(low, -torch.ones(1, 2, 20))
    assert ChunkDiffusion().train_steps == 100  # the paper's forward steps, the default


def _model_and_observation():
    from kstar_rl.modules import KStarConfig, KStarDiffuser
    from kstar_rl.modules.example_batch import policy_batch

    torch.manual_seed(0)
    model = KStarDiffuser(KStarConfig.cpu()).eval()
    return model, policy_batch(batch=2, seed=4).get("observation")


def test_the_function_compile_traces_is_the_eager_keyframe_call():
    """`keyframes_from_inputs` (what `KStarActor(compile=True)` compiles whole), run eagerly
    on the same noise, gives `sample`'s chunk and joints."""
    model, observation = _model_and_observation()
    with torch.inference_mode():
        chunk, joints = model.sample(observation, 6, "ddim", torch.Generator().manual_seed(1))
        shape = (2, model.config.chunk, model.codec.model_dim)
        noise = randn_tensor(shape, generator=torch.Generator().manual_seed(1))
        traced, traced_joints = keyframes_from_inputs(
            model, *model.network_inputs(observation), noise,
            model.diffusion.timesteps("ddim", 6), model.diffusion.ddim_update(6).table(),
        )  # fmt: skip
    torch.testing.assert_close(traced, chunk, rtol=0, atol=1e-6)
    torch.testing.assert_close(traced_joints, joints, rtol=0, atol=0)


@pytest.mark.slow
def test_compiled_sampling_equals_eager_sampling():
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from kstar_rl.modules import KStarActor

    model, observation = _model_and_observation()

    def chunk(actor):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(TensorDict({"observation": observation}, [2]))["action_chunk"]

    eager = chunk(KStarActor(model, steps=5))
    compiled = chunk(KStarActor(model, steps=5, compile=True))
    torch.testing.assert_close(compiled, eager, rtol=1e-4, atol=1e-5)


def test_training_noise_is_ddpms_forward_process():
    diffusion = ChunkDiffusion(100, "squaredcos_cap_v2", "epsilon")
    clean = torch.rand(64, 2, 20, dtype=torch.float64) * 2 - 1
    noisy, noise, step = diffusion.add_noise(clean, torch.Generator().manual_seed(0))
    assert step.shape == (64,) and step.min() >= 0 and step.max() <= 99 and len(step.unique()) > 20
    alpha = diffusion.scheduler.alphas_cumprod.double()[step].view(-1, 1, 1)
    torch.testing.assert_close(noisy, alpha.sqrt() * clean + (1 - alpha).sqrt() * noise)
    assert noisy.dtype == noise.dtype == torch.float64
    again = diffusion.add_noise(clean, torch.Generator().manual_seed(0))
    assert all(torch.equal(a, b) for a, b in zip(again, (noisy, noise, step), strict=True))
    assert diffusion.target(clean, noise) is noise
    assert ChunkDiffusion(100, prediction_type="sample").target(clean, noise) is clean


def test_samplers_their_timesteps_and_refusals():
    diffusion = ChunkDiffusion(100)
    assert diffusion.timesteps("ddim", 1).tolist() == [99]  # trailing: from t = T - 1
    assert diffusion.timesteps("ddim", 10).tolist() == list(range(99, 0, -10))
    assert diffusion.timesteps("ddpm", 100).tolist() == list(range(99, -1, -1))
    assert diffusion.sampler("ddim", 10) is diffusion.sampler("ddim", 10)  # built once
    assert type(diffusion.sampler("ddpm", 5)).__name__ == "DDPMScheduler"
    with pytest.raises(ValueError, match=r"sampler must be one of \['ddim', 'ddpm'\], got 'euler'"):
        diffusion.sampler("euler", 10)
    for steps in (0, 101):
        with pytest.raises(
            ValueError, match=rf"inference steps must be in \[1, 100\], got {steps}"
        ):
            diffusion.sampler("ddim", steps)
    assert diffusion.sampler("ddim", 100).config.clip_sample  # every sampler clips like training


@pytest.mark.parametrize("kind", ["ddim", "ddpm"])
def test_a_perfect_clean_prediction_is_what_sampling_returns(kind):
    """With the denoiser predicting the clean chunk, a chain whose every prediction is c ends
    at c (DDIM exactly; DDPM's last step adds no noise), clipped to [-1, 1]."""
    diffusion = ChunkDiffusion(100, prediction_type="sample")
    target = torch.linspace(-0.9, 0.9, 40).reshape(1, 2, 20)
    seen = []

    def denoise(x, k):
        seen.append(k)
        return target.expand_as(x)

    out = diffusion.sample(denoise, (3, 2, 20), kind, 10, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, target.expand(3, 2, 20), atol=1e-5, rtol=0)
    assert seen == list(range(10))  # each step's index, in order
    beyond = diffusion.sample(lambda x, k: torch.full_like(x, 5.0), (1, 2, 20), kind, 10)
    assert torch.equal(beyond, torch.ones(1, 2, 20))


def test_each_rows_noise_comes_from_its_own_generator():
    diffusion = ChunkDiffusion(100)

    def denoise(x, k):
        return 0.1 * x

    rows = [torch.Generator().manual_seed(s) for s in (1, 2)]
    both = diffusion.sample(denoise, (2, 2, 20), "ddim", 4, rows)
    alone = diffusion.sample(denoise, (1, 2, 20), "ddim", 4, [torch.Generator().manual_seed(2)])
    torch.testing.assert_close(both[1:], alone)
    assert not torch.allclose(both[0], both[1])


def test_the_chain_on_the_table_is_the_update_step_by_step():
    for prediction_type in ("epsilon", "sample"):
        diffusion = ChunkDiffusion(100, prediction_type=prediction_type)
        update = diffusion.ddim_update(10)
        x = torch.randn(2, 2, 20, generator=torch.Generator().manual_seed(3))

        def denoise(sample, k):
            return torch.sin(sample * (k + 1))

        expected = x
        for k in range(10):
            expected = update(denoise(expected, k), k, expected)
        chained = ddim_chain(denoise, x, update.table(), prediction_type == "epsilon", update.clip)
        torch.testing.assert_close(chained, expected.clamp(-1, 1), rtol=0, atol=1e-6)
        assert update.table() is update.table("cpu") and update.table().shape == (10, 4)
