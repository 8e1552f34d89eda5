"""The policy update's fast path against its reference: precomputed adaLN modulation per DDIM
step and a float32 DDIM update give the same chunk as the per-step float64 loop."""

import pytest
import torch

from omega0.models.diffusion import DiffusionConfig, NoiseSchedule
from omega0.models.dit import ActionDiT, ActionDiTConfig


def _trained_like_dit() -> ActionDiT:
    torch.manual_seed(0)
    dit = ActionDiT(ActionDiTConfig(width=32, depth=2, heads=2), action_dim=66, horizon=25)
    for p in dit.parameters():  # leave the zero init so that every path carries signal
        torch.nn.init.normal_(p, std=0.05)
    return dit.eval()


def _condition(B=2, W=32, Nc=30):
    g = torch.Generator().manual_seed(1)
    return torch.randn(B, Nc, W, generator=g), torch.ones(B, Nc, dtype=torch.bool), torch.randn(B, W, generator=g)


def test_precomputed_modulation_gives_the_same_x0():
    dit = _trained_like_dit()
    cond, mask, pooled = _condition()
    ts = NoiseSchedule(DiffusionConfig()).ddim_timesteps(10)
    fast = dit.prepare(cond, mask, pooled, timesteps=ts)
    slow = dit.prepare(cond, mask, pooled)
    assert sorted(fast["mod"]) == sorted(ts) and slow["mod"] == {}
    z, clean = torch.randn(2, 25, 66), torch.zeros(2, 25, dtype=torch.bool)
    with torch.no_grad():
        for t in (ts[0], ts[4], ts[-1]):
            tt = torch.full((2,), t)
            assert torch.allclose(dit(z, tt, clean, prepared=fast), dit(z, tt, clean, prepared=slow), atol=1e-6)
        # a timestep that was not precomputed, or mixed timesteps, fall back to the full computation
        mixed = torch.tensor([ts[0], 500])
        assert torch.allclose(dit(z, mixed, clean, prepared=fast), dit(z, mixed, clean, cond, mask, pooled), atol=1e-6)


@pytest.mark.parametrize("eta", [0.0, 0.5])
def test_float32_ddim_matches_the_float64_reference(eta):
    dit = _trained_like_dit()
    cond, mask, pooled = _condition()
    sched = NoiseSchedule(DiffusionConfig(eta=eta))
    noise = torch.randn(2, 25, 66, generator=torch.Generator().manual_seed(2))
    prefix = torch.randn(2, 3, 66)
    ts = sched.ddim_timesteps(10)
    fast_prep = dit.prepare(cond, mask, pooled, timesteps=ts)
    fast = sched.ddim_sample(lambda z, t, c: dit(z, t, c, prepared=fast_prep), noise, prefix=prefix,
                             generator=torch.Generator().manual_seed(3))
    ref = sched.ddim_sample_reference(lambda z, t, c: dit(z, t, c, cond, mask, pooled), noise, prefix=prefix,
                                      generator=torch.Generator().manual_seed(3))
    assert fast.dtype == ref.dtype == torch.float32
    assert torch.equal(fast[:, :3], prefix) and torch.equal(ref[:, :3], prefix)
    assert (fast - ref).abs().max() < 1e-4
    assert (fast - ref).abs().max() < 1e-3 * ref.abs().max()
    assert not torch.allclose(fast, noise)  # it did denoise


def test_coefficients_reproduce_the_ddim_update():
    sched = NoiseSchedule(DiffusionConfig())
    coefs = sched.ddim_coefficients(10, 0.0)
    assert [c[0] for c in coefs] == sched.ddim_timesteps(10)
    assert coefs[-1][1:] == (0.0, 1.0, 0.0)  # the last step returns x0_hat itself
    abar = sched.alphas_cumprod
    t, c_z, c_x0, _ = coefs[3]
    a_t, a_prev = abar[t], abar[coefs[4][0]]
    z, x0 = torch.randn(5, dtype=torch.float64), torch.randn(5, dtype=torch.float64)
    eps = (z - a_t.sqrt() * x0) / (1 - a_t).sqrt()
    assert torch.allclose(c_z * z + c_x0 * x0, a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps, atol=1e-12)
