"""`DDIMUpdate` against diffusers' `DDIMScheduler.step`: the same chain, to the bit."""

import pytest
import torch
from diffusers.utils.torch_utils import randn_tensor

from kstar_rl.modules.diffusion import ChunkDiffusion, DDIMUpdate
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
    with pytest.raises(ValueError, match="v_prediction"):
        DDIMUpdate(scheduler)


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
