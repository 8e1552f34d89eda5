import torch

from omega0.models.dit import ActionDiT, ActionDiTConfig, ConditionFusion, DiTBlock, StateEncoder


def _inputs(B=2, H=25, W=32, Nc=30):  # condition: 25 motion tokens first, then text/state
    return (torch.randn(B, H, 66), torch.randint(0, 1000, (B,)), torch.zeros(B, H, dtype=torch.bool),
            torch.randn(B, Nc, W), torch.ones(B, Nc, dtype=torch.bool), torch.randn(B, W))


def test_adaln_zero_blocks_are_identity_and_output_is_zero_at_init():
    torch.manual_seed(0)
    dit = ActionDiT(ActionDiTConfig(width=32, depth=2, heads=2), action_dim=66, horizon=25)
    z, t, clean, cond, mask, pooled = _inputs()
    assert torch.equal(dit(z, t, clean, cond, mask, pooled), torch.zeros(2, 25, 66))
    x = torch.randn(2, 25, 32)
    c = torch.randn(2, 32)
    blk = dit.blocks[0]
    assert isinstance(blk, DiTBlock)
    assert torch.equal(blk(x, c, cond, mask), x)


def test_dit_depends_on_time_condition_and_clean_flags_after_training_moves_weights():
    torch.manual_seed(0)
    dit = ActionDiT(ActionDiTConfig(width=32, depth=2, heads=2), action_dim=66, horizon=25)
    for p in dit.parameters():  # leave the zero init: every path must carry signal
        torch.nn.init.normal_(p, std=0.05)
    z, t, clean, cond, mask, pooled = _inputs()
    out = dit(z, t, clean, cond, mask, pooled)
    assert not torch.allclose(out, dit(z, t + 1, clean, cond, mask, pooled))
    assert not torch.allclose(out, dit(z, t, clean, cond + 1, mask, pooled))
    flagged = clean.clone()
    flagged[:, :3] = True
    assert not torch.allclose(out, dit(z, t, flagged, cond, mask, pooled))
    # masked condition tokens are ignored
    mask2 = mask.clone()
    mask2[:, -1] = False
    cond2 = cond.clone()
    cond2[:, -1] += 100
    assert torch.allclose(dit(z, t, clean, cond, mask2, pooled), dit(z, t, clean, cond2, mask2, pooled), atol=1e-5)


def test_condition_fusion_with_and_without_state():
    torch.manual_seed(0)
    h_m, text, tmask = torch.randn(2, 25, 16), torch.randn(2, 5, 8), torch.ones(2, 5, dtype=torch.bool)
    fuse = ConditionFusion(16, 8, 32, 2, 1, 25, use_state=True)
    f_state = StateEncoder(49, 32, 64)(torch.randn(2, 49))
    tok, mask, pooled = fuse(h_m, text, tmask, f_state)
    assert tok.shape == (2, 31, 32) and mask.shape == (2, 31) and pooled.shape == (2, 32)
    tok, mask, _ = ConditionFusion(16, 8, 32, 2, 1, 25, use_state=False)(h_m, text, tmask, None)
    assert tok.shape == (2, 30, 32)


def test_frame_condition_is_a_direct_per_frame_path():
    """With the blocks at their zero init (identity), frame j of x0_hat sees motion token j only."""
    torch.manual_seed(0)
    dit = ActionDiT(ActionDiTConfig(width=32, depth=2, heads=2), action_dim=66, horizon=25)
    for lin in (dit.final_ada[1], dit.out):
        torch.nn.init.normal_(lin.weight, std=0.1)
    z, t, clean, cond, mask, pooled = _inputs()
    cond2 = cond.clone()
    cond2[:, 3] += 1.0
    diff = (dit(z, t, clean, cond, mask, pooled) - dit(z, t, clean, cond2, mask, pooled)).abs().amax(dim=(0, 2))
    assert diff[3] > 1e-3 and torch.all(diff[torch.arange(25) != 3] == 0)
    off = ActionDiT(ActionDiTConfig(width=32, depth=2, heads=2, frame_condition=False), action_dim=66, horizon=25)
    off.load_state_dict({k: v for k, v in dit.state_dict().items() if not k.startswith("frame_proj")})
    assert torch.equal(off(z, t, clean, cond, mask, pooled), off(z, t, clean, cond2, mask, pooled))
