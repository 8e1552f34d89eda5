import pytest
import torch

from omega0.models.diffusion import DiffusionConfig, NoiseSchedule, prefix_mask, sample_rtc_prefix, x0_loss


def test_schedule_is_named_and_validated():
    s = NoiseSchedule(DiffusionConfig())
    assert s.config.schedule == "squaredcos_cap_v2"
    ab = s.alphas_cumprod
    assert ab.shape == (1000,) and (ab[1:] < ab[:-1]).all() and 0 < ab[-1] < 1e-3
    with pytest.raises(ValueError, match="did you mean 'squaredcos_cap_v2'"):
        DiffusionConfig(schedule="squaredcos_cap")
    assert s.ddim_timesteps(10)[0] == 999 and len(set(s.ddim_timesteps(10))) == 10


@pytest.mark.parametrize("steps,eta", [(1, 0.0), (10, 0.0), (20, 1.0)])
def test_ddim_with_oracle_x0_returns_x0(steps, eta):
    s = NoiseSchedule(DiffusionConfig())
    x0 = torch.randn(3, 25, 66)
    out = s.ddim_sample(lambda z, t, clean: x0, torch.randn(3, 25, 66), steps=steps, eta=eta,
                        generator=torch.Generator().manual_seed(0))
    assert torch.allclose(out, x0, atol=1e-5)


def test_ddim_is_deterministic_given_noise_and_keeps_prefix_exactly():
    s = NoiseSchedule(DiffusionConfig())
    seen = []

    def denoise(z, t, clean):
        seen.append((z[:, :4].clone(), clean.clone()))
        return torch.tanh(z) * 0.5

    noise = torch.randn(2, 25, 66)
    prefix = torch.randn(2, 4, 66)
    a = s.ddim_sample(denoise, noise, steps=5, prefix=prefix)
    b = s.ddim_sample(denoise, noise, steps=5, prefix=prefix)
    assert torch.equal(a, b)
    assert torch.equal(a[:, :4], prefix)  # bit-exact
    for z_prefix, clean in seen:  # the network saw the clean prefix, flagged clean, at every step
        assert torch.equal(z_prefix, prefix)
        assert clean[:, :4].all() and not clean[:, 4:].any()
    c = s.ddim_sample(denoise, torch.randn(2, 25, 66), steps=5, prefix=prefix)
    assert not torch.equal(a[:, 4:], c[:, 4:])


def test_rtc_prefix_lengths_and_loss_mask():
    M = sample_rtc_prefix(1000, 8, 25, generator=torch.Generator().manual_seed(0))
    assert M.min() == 0 and M.max() == 8
    mask = prefix_mask(torch.tensor([0, 3]), 5)
    assert mask.tolist() == [[False] * 5, [True] * 3 + [False] * 2]
    pred = torch.zeros(2, 5, 3, requires_grad=True)
    loss = x0_loss(pred, torch.ones(2, 5, 3), ~mask)
    loss.backward()
    assert torch.equal(pred.grad[1, :3], torch.zeros(3, 3)) and (pred.grad[1, 3:] != 0).all()
    assert loss.item() == pytest.approx(1.0)


def test_training_timesteps_put_the_high_noise_share_at_the_top():
    from omega0.models.diffusion import DiffusionConfig, NoiseSchedule

    g = torch.Generator().manual_seed(0)
    t = NoiseSchedule(DiffusionConfig(high_noise_share=0.5, high_noise_from=0.8)).sample_timesteps(20000, generator=g)
    assert 0 <= int(t.min()) and int(t.max()) <= 999
    top = float((t >= 800).float().mean())  # 0.5 + 0.5 * 0.2 = 0.6 expected
    assert abs(top - 0.6) < 0.02
    u = NoiseSchedule(DiffusionConfig(high_noise_share=0.0)).sample_timesteps(20000, generator=g)
    assert abs(float((u >= 800).float().mean()) - 0.2) < 0.02
