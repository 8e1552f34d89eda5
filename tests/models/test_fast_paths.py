"""The models' fast paths (on by default) against the forms first written: attention as matmuls
on CPU vs F.scaled_dot_product_attention, the predictor's shared query stacks vs per-example."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from omega0.models.layers import Attention, math_attention
from omega0.models.rope import AxialRoPE, grid_positions


def test_math_attention_matches_sdpa_forward_and_backward():
    torch.manual_seed(0)
    q, k, v = (torch.randn(3, 4, n, 32, requires_grad=True) for n in (7, 11, 11))
    mask = torch.rand(3, 1, 1, 11) > 0.3
    mask[:, ..., 0] = True  # every row keeps a key, as in the model
    g = torch.randn(3, 4, 7, 32)
    grads = []
    for fn in (math_attention, lambda q, k, v, m: F.scaled_dot_product_attention(q, k, v, attn_mask=m)):
        for t in (q, k, v):
            t.grad = None
        y = fn(q, k, v, mask)
        y.backward(g)
        grads.append((y.detach(), *(t.grad.clone() for t in (q, k, v))))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b)


def test_attention_module_switch_keeps_its_output():
    torch.manual_seed(0)
    att = Attention(64, 2, AxialRoPE(32))
    pos = att.rope.angles(grid_positions(1, 3, 4))
    x = torch.randn(2, 12, 64)
    mask = torch.ones(2, 12, dtype=torch.bool)
    mask[1, 8:] = False
    outs = []
    for on in (True, False):
        att.math_attention = on
        outs.append(att(x, x_pos=pos, ctx_mask=mask))
    torch.testing.assert_close(outs[0], outs[1])


def test_shared_query_stacks_are_as_accurate_as_per_example():
    """Outputs and query gradients of both forms against a float64 run: the shared form's error
    is the per-example form's (the query gradients are sums with much cancellation, so both are
    ~1e-4 off in float32; neither is closer to the truth)."""
    import copy

    from omega0.models.predictor import JointPredictor, PredictorConfig, PredictorShapes

    torch.manual_seed(0)
    shapes = PredictorShapes(horizon=6, img_dim=16, img_grid=(2, 2), img_cell=8.0, text_dim=8, vlm_dim=0,
                             latent_channels=4, latent_grid=(1, 2, 2), latent_cell=8.0)
    pred = JointPredictor(PredictorConfig(width=32, heads=2, mlp_ratio=2.0), shapes)
    args = (torch.randn(3, 4, 16), torch.randn(3, 5, 8), torch.ones(3, 5, dtype=torch.bool),
            torch.tensor([0, 1, 2]))

    def run(shared: bool, dtype):
        p = copy.deepcopy(pred).to(dtype)
        p.shared_queries = shared
        h, y = p(*(a.to(dtype) if a.is_floating_point() else a for a in args))
        (h.square().sum() + y.square().sum()).backward()
        return [t.detach().double() for t in (h, y, p.motion_queries.grad, p.video_queries.grad)]

    truth = run(False, torch.float64)
    for fast, ref, exact in zip(run(True, torch.float32), run(False, torch.float32), truth, strict=True):
        err_fast, err_ref = float((fast - exact).abs().max()), float((ref - exact).abs().max())
        assert err_fast <= 2 * err_ref + 1e-6, (err_fast, err_ref)
    assert all(torch.allclose(a, b, rtol=1e-12, atol=1e-12) for a, b in
               zip(run(True, torch.float64)[:2], truth[:2], strict=True))
