"""`DDIMUpdate` against diffusers' `DDIMScheduler.step`: the same chain, to the bit."""

import pytest
import torch

from kstar_rl.modules.diffusion import ChunkDiffusion, DDIMUpdate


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
