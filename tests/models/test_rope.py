import torch

from omega0.models.rope import AxialRoPE, grid_positions, no_positions, time_positions


def logits(rope, q, k, pq, pk):
    return (rope(q, pq) * rope(k, pk)).sum(-1)  # (B, h, N) paired logits


def test_logits_depend_only_on_relative_position_along_each_axis():
    torch.manual_seed(0)
    rope = AxialRoPE(head_dim=24, num_axes=3)
    q, k = torch.randn(2, 3, 10, 24), torch.randn(2, 3, 10, 24)
    pq, pk = torch.randn(10, 3) * 5, torch.randn(10, 3) * 5
    base = logits(rope, q, k, pq, pk)
    for axis in range(3):
        shift = torch.zeros(3)
        shift[axis] = 3.7
        assert torch.allclose(logits(rope, q, k, pq + shift, pk + shift), base, atol=1e-4)
    # shifting all axes at once, by different amounts, also leaves logits unchanged
    s = torch.tensor([1.5, -2.0, 4.0])
    assert torch.allclose(logits(rope, q, k, pq + s, pk + s), base, atol=1e-4)
    # but changing the relative offset along any single axis changes them
    for axis in range(3):
        shift = torch.zeros(3)
        shift[axis] = 1.0
        assert not torch.allclose(logits(rope, q, k, pq + shift, pk), base, atol=1e-3)


def test_zero_position_is_identity_and_norm_is_preserved():
    rope = AxialRoPE(head_dim=16, num_axes=3)
    x = torch.randn(1, 2, 5, 16)
    assert torch.equal(rope(x, no_positions(5)), x)
    assert rope(x, None) is x
    y = rope(x, torch.randn(5, 3))
    assert torch.allclose(y.norm(dim=-1), x.norm(dim=-1), atol=1e-5)
    # 16 = 3 chunks of 4 + 4 unrotated channels
    assert torch.equal(y[..., 12:], x[..., 12:])


def test_precomputed_angles_match_positions():
    rope = AxialRoPE(head_dim=12)
    x, pos = torch.randn(2, 2, 6, 12), torch.randn(6, 3)
    assert torch.allclose(rope(x, pos), rope(x, rope.angles(pos)))


def test_position_helpers_use_the_right_axes():
    t = time_positions(4)
    assert torch.equal(t[:, 0], torch.arange(4.0)) and not t[:, 1:].any()
    g = grid_positions(2, 2, 3)
    assert g.shape == (12, 3)
    assert torch.equal(g[:, 0], torch.tensor([0.0] * 6 + [1.0] * 6))
    assert torch.equal(g[:3, 2], torch.tensor([0.0, 1.0, 2.0]))
    img = grid_positions(1, 2, 2)
    assert not img[:, 0].any()  # 2-D: t axis unused


def test_fused_rotation_equals_the_first_written_one():
    """The fused rotation (the default) gives the same values as the stack form, and gradients to
    float tolerance, on a transposed (B, h, N, hd) input as attention passes it."""
    torch.manual_seed(0)
    rope = AxialRoPE(32)  # 3 chunks of 10 channels and 2 left unrotated
    ang = rope.angles(grid_positions(2, 3, 4, cell=1.5))
    x0 = torch.randn(2, 24, 4, 32).transpose(1, 2)
    g = torch.randn(2, 4, 24, 32)
    out = {}
    for fused in (True, False):
        rope.fused_rotation = fused
        x = x0.clone().requires_grad_(True)
        y = rope(x, ang)
        y.backward(g)
        out[fused] = (y.detach(), x.grad)
    assert torch.equal(out[True][0], out[False][0])
    torch.testing.assert_close(out[True][1], out[False][1])
