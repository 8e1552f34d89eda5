"""The motion codec (the simulator's SONIC-shaped latent controller): shapes, FSQ, checkpoint, accuracy."""

import numpy as np
import pytest
import torch

from omega0.embodiment import LATENT_DIM, LATENT_TOKEN_DIM, LATENT_TOKENS
from omega0.sim.controller import (
    FRAME_DIM,
    FSQ,
    PROPRIO_DIM,
    MotionCodec,
    MotionCodecConfig,
    get_codec_config,
    proprio_to_frame,
)


def test_codec_shapes_and_latent_layout():
    codec = MotionCodec(get_codec_config("tiny"))
    ref, pro = torch.randn(5, 10, FRAME_DIM), torch.randn(5, PROPRIO_DIM)
    z = codec.encode(ref, pro)
    assert z.shape == (5, LATENT_DIM) == (5, LATENT_TOKENS * LATENT_TOKEN_DIM)
    assert codec.decode(z, pro).shape == (5, FRAME_DIM)
    assert codec.decode_window(z, pro).shape == (5, 10, FRAME_DIM)
    with pytest.raises(ValueError, match="reference window"):
        codec.encode(torch.randn(5, 9, FRAME_DIM), pro)
    with pytest.raises(ValueError, match="latent"):
        codec.decode(torch.randn(5, 63), pro)


def test_fsq_levels_bounds_and_straight_through():
    fsq = FSQ(32)
    h = torch.randn(4096) * 5
    h.requires_grad_(True)
    q = fsq(h)
    values = torch.unique(q.detach())
    assert len(values) <= 32
    assert torch.allclose(fsq.grid(), torch.linspace(-1, 1, 32))
    # every value lies on the grid
    assert torch.min(torch.abs(q.detach()[:, None] - fsq.grid()[None]), dim=1).values.max() < 1e-6
    assert set(fsq.codes(q.detach()).tolist()) <= set(range(32))
    q.sum().backward()
    assert torch.allclose(h.grad, 1 - torch.tanh(h.detach()) ** 2, atol=1e-5)  # straight-through: d tanh


def test_latent_bounds_cover_what_the_encoder_emits():
    codec = MotionCodec(get_codec_config("tiny"))
    low, high = codec.latent_bounds()
    assert low.shape == high.shape == (LATENT_DIM,)
    z = codec.encode(torch.randn(64, 10, FRAME_DIM) * 100, torch.randn(64, PROPRIO_DIM) * 100).detach().numpy()
    assert np.all(z >= low) and np.all(z <= high)
    assert len(np.unique(z)) <= 32


def test_config_validation_and_presets():
    with pytest.raises(ValueError):
        MotionCodecConfig(token_dim=16)
    with pytest.raises(KeyError, match="did you mean"):
        get_codec_config("sym")


def test_save_load_roundtrip_and_loud_failures(tmp_path):
    codec = MotionCodec(get_codec_config("tiny"))
    codec.set_normalization(np.full((10, FRAME_DIM), 0.1), np.full((10, FRAME_DIM), 2.0), np.zeros(33), np.ones(33))
    codec.save(tmp_path / "c", {"note": "x"})
    back = MotionCodec.load(tmp_path / "c")
    ref, pro = torch.randn(3, 10, FRAME_DIM), torch.randn(3, PROPRIO_DIM)
    assert torch.equal(codec.encode(ref, pro), back.encode(ref, pro))
    assert back.training_report == {"note": "x"}
    (tmp_path / "c" / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        MotionCodec.load(tmp_path / "c")


def test_absolute_joints_make_the_latent_independent_of_the_current_joints_offset():
    """relative_joints=False: the encoded reference is absolute, so the anchor is zero and
    decode(latent, proprio) is the normalized output alone, not current joints + offset."""
    rel = MotionCodec(MotionCodecConfig(hidden=32, depth=1))
    ab = MotionCodec(MotionCodecConfig(hidden=32, depth=1, relative_joints=False))
    pro = torch.randn(4, PROPRIO_DIM)
    assert torch.equal(rel.anchor(pro)[:, :29], pro[:, :29]) and torch.all(rel.anchor(pro)[:, 29:] == 0)
    assert torch.all(ab.anchor(pro) == 0)
    ab.load_state_dict(rel.state_dict())
    z = torch.zeros(4, LATENT_DIM)
    diff = rel.decode(z, pro) - ab.decode(z, pro)
    assert torch.allclose(diff[:, :29], pro[:, :29], atol=1e-6) and torch.allclose(diff[:, 29:], torch.zeros(4, 4))


def test_latent_noise_and_temporal_term_in_the_codec_loss():
    torch.manual_seed(0)
    ref, pro = torch.randn(8, 10, FRAME_DIM), torch.randn(8, PROPRIO_DIM)
    plain = MotionCodec(MotionCodecConfig(hidden=32, depth=1))
    noisy = MotionCodec(MotionCodecConfig(hidden=32, depth=1, latent_noise=0.5, temporal_weight=2.0))
    noisy.load_state_dict(plain.state_dict())
    a, _ = plain.compute_loss(ref, pro)
    assert torch.equal(a, plain.compute_loss(ref, pro)[0])  # no noise: deterministic
    b1, b2 = noisy.compute_loss(ref, pro)[0], noisy.compute_loss(ref, pro)[0]
    assert not torch.equal(b1, b2)  # the decoder sees a freshly perturbed latent each time
    nref, npro = ref + 0.3 * torch.randn_like(ref), pro
    torch.manual_seed(1)
    with_next, m = noisy.compute_loss(ref, pro, nref, npro)
    torch.manual_seed(1)
    without, _ = noisy.compute_loss(ref, pro)
    u0 = torch.tanh(noisy.encode_continuous(ref, pro))
    u1 = torch.tanh(noisy.encode_continuous(nref, npro))
    expected = (u1 - u0).square().sum(-1).mean().detach()
    assert m["latent_diff_sq"] == pytest.approx(float(expected), rel=1e-5)
    assert float((with_next - without).detach()) == pytest.approx(2.0 * float(expected), rel=1e-4)
    with pytest.raises(ValueError, match="latent_noise"):
        MotionCodecConfig(latent_noise=-0.1)


def test_consecutive_samples_finds_motion_boundaries():
    from omega0.sim.codec import FitConfig, consecutive_samples, fit_codec, windows_from_motion

    rng = np.random.default_rng(0)
    t = np.linspace(0, 2, 40)[:, None]
    motions = [np.repeat(np.sin(t) * 0.5 + 0.3 * k, FRAME_DIM, axis=1).astype(np.float32) for k in range(3)]
    parts = [windows_from_motion(m, 10, rng, far_fraction=0.0) for m in motions]
    ref, pro = (np.concatenate(x) for x in zip(*parts, strict=True))
    ok = consecutive_samples(ref)
    assert ok.shape == (len(ref) - 1,)
    boundaries = np.flatnonzero(~ok)
    assert boundaries.tolist() == [38, 77]  # 39 samples per 40-frame motion; the jump between motions
    codec, report = fit_codec(ref, pro, MotionCodecConfig(hidden=16, depth=1, temporal_weight=0.1),
                              FitConfig(steps=3, batch_size=8), progress=False)
    assert "latent_diff_sq" in report["final_train_metrics"]


SMALL_FIT = dict(preset="tiny", source="synthetic", motions=4, closed_loop_motions=0, steps=30, track_episodes=0)


@pytest.fixture
def tiny_codec_dir(tmp_path):
    """A tiny codec fitted on a few synthetic motions, for the fine-tuning tests."""
    from omega0.sim.codec import FitControllerConfig, fit_controller

    fit_controller(FitControllerConfig(out=str(tmp_path / "base"), **SMALL_FIT))
    return tmp_path / "base"


@pytest.mark.slow
def test_decoder_only_fine_tune_keeps_the_latents(tmp_path, tiny_codec_dir):
    """--init --decoder-only: the decoder learns, the encoder's latents stay bit for bit (a policy
    trained on them keeps working); a fine-tune of the whole codec does change them."""
    import copy

    from omega0.sim.codec import (
        FitConfig,
        FitControllerConfig,
        fit_codec,
        fit_controller,
        same_latents,
        synthetic_samples,
    )

    report = fit_controller(FitControllerConfig(out=str(tmp_path / "ft"), init=str(tiny_codec_dir),
                                                decoder_only=True, seed=3, **SMALL_FIT))
    base, ft = MotionCodec.load(tiny_codec_dir), MotionCodec.load(tmp_path / "ft")
    ref, pro = synthetic_samples(2, 240, base.config.window, seed=11)
    assert report["latents_unchanged"] and report["init"] == str(tiny_codec_dir)
    assert same_latents(base, ft, ref, pro)
    assert not torch.equal(base.decoder[0].weight, ft.decoder[0].weight)  # the decoder did train
    whole, _ = fit_codec(ref, pro, fit=FitConfig(steps=30, batch_size=64, seed=3), progress=False,
                         init=copy.deepcopy(base))
    assert not same_latents(base, whole, ref, pro)
    with pytest.raises(ValueError, match="--init"):
        FitControllerConfig(decoder_only=True)


@pytest.mark.slow
def test_a_larger_decoder_under_the_frozen_encoder(tmp_path, tiny_codec_dir):
    """--decoder-hidden/--decoder-depth with --init --decoder-only: a fresh decoder of that size, the
    latents bit for bit; the size is saved with the checkpoint; only the decoder's size may change."""
    import dataclasses

    from omega0.sim.codec import (
        FitControllerConfig,
        fit_controller,
        same_latents,
        synthetic_samples,
        with_new_decoder,
    )

    fit_controller(FitControllerConfig(out=str(tmp_path / "big"), init=str(tiny_codec_dir), decoder_only=True,
                                       decoder_hidden=48, decoder_depth=2, **SMALL_FIT))
    base, big = MotionCodec.load(tiny_codec_dir), MotionCodec.load(tmp_path / "big")
    assert big.config.decoder_size() == (48, 2) and base.config.decoder_size() == (32, 1)
    assert big.decoder[0].weight.shape == (48, 64 + 33) and len(big.decoder) == 5
    ref, pro = synthetic_samples(2, 240, base.config.window, seed=11)
    assert same_latents(base, big, ref, pro)
    with pytest.raises(ValueError, match="only the decoder"):
        with_new_decoder(base, dataclasses.replace(base.config, hidden=64, decoder_hidden=48))
    with pytest.raises(ValueError, match="positive"):
        MotionCodecConfig(decoder_hidden=0)


def test_proprio_reorder():
    p = torch.arange(33.0)
    f = proprio_to_frame(p)
    assert f[:29].tolist() == list(range(29))
    assert f[29:].tolist() == [30.0, 31.0, 32.0, 29.0]  # vx, vy, yaw rate, height


def test_shipped_checkpoint_reconstructs_held_out_motions():
    """Encode -> decode with the shipped codec on synthetic motions it was not trained on."""
    from omega0.sim.codec import g1_joint_limits, reconstruction_error, synthetic_motion, windows_from_motion

    codec = MotionCodec.load_default()
    rng, limits = np.random.default_rng(424242), g1_joint_limits()  # a seed the training never used
    samples = [windows_from_motion(synthetic_motion(rng, 120, limits), codec.config.window, rng, far_fraction=0.0)
               for _ in range(8)]
    ref, pro = (np.concatenate(x) for x in zip(*samples, strict=True))
    err = reconstruction_error(codec, ref, pro)
    # measured with the shipped (absolute-joint) checkpoint: joints ~0.0096 rad, base velocity
    # ~0.007 m/s, height ~0.003 m (the relative-joint codec before it: 0.003 rad)
    assert codec.config.relative_joints is False
    assert err["joint_mae_rad"] < 0.015
    assert err["base_velocity_mae_mps"] < 0.02
    assert err["height_mae_m"] < 0.01
    # the decoder must actually use the latent: a zero latent is far worse
    with torch.no_grad():
        r, p = torch.as_tensor(ref), torch.as_tensor(pro)
        blind = (codec.decode(torch.zeros(len(r), LATENT_DIM), p) - r[:, 0]).abs()[:, :29].mean()
    assert blind > 3 * err["joint_mae_rad"]
    z = codec.encode_numpy(ref[0], pro[0])
    assert z.shape == (LATENT_DIM,) and z.dtype == np.float32
    assert np.allclose(z, np.round((z + 1) * 15.5) / 15.5 - 1, atol=1e-6)  # on the FSQ grid


def test_sim_latent_controller_follows_an_encoded_reference():
    """Controller contract: step(latent 64, hand 2) -> 49-D state; the world tracks the encoded reference."""
    import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)

    from omega0.sim.controller import SimLatentController
    from omega0.sim.scene import new_scene
    from omega0.sim.world import World

    codec = MotionCodec.load_default()
    world = World(new_scene())
    try:
        ctl = SimLatentController(world, codec)
        assert ctl.fps == 30 and ctl.embodiment == "g1_dex3"
        state = ctl.reset()
        assert state.shape == (49,) and state.dtype == np.float32
        start = world.proprio()
        goal = start[:29].copy()
        goal[[18, 25]] += 0.3  # both elbows bend by 0.3 rad over the motion
        frames = np.tile(np.concatenate([goal, [0.0, 0.0, 0.0, start[29]]]), (10, 1)).astype(np.float32)
        for _ in range(20):
            state = ctl.step(codec.encode_numpy(frames, world.proprio()), np.array([0.0, 1.0]))
        assert np.all(np.isfinite(state))
        assert np.abs(world.proprio()[[18, 25]] - goal[[18, 25]]).max() < 0.02
        assert world.hand_command()[1] == pytest.approx(1.0)
        with pytest.raises(ValueError, match="latent"):
            ctl.step(np.zeros(63), np.zeros(2))
        with pytest.raises(ValueError, match="finite"):
            ctl.step(np.full(64, np.nan), np.zeros(2))
    finally:
        world.close()


def test_per_task_expert_episodes_and_their_flag():
    from omega0.sim.cli import _task_counts
    from omega0.sim.codec.samples import _episodes_of

    counts = {"*": 4, **dict(_task_counts("clean_bed=16,mop_floor=0"))}
    assert [_episodes_of(counts, t) for t in ("clean_bed", "mop_floor", "wipe_table")] == [16, 0, 4]
    assert _episodes_of(3, "clean_bed") == 3
    with pytest.raises(ValueError, match="'clean_bed16' is not TASK=N"):
        _task_counts("clean_bed16")
    with pytest.raises(ValueError, match="did you mean 'clean_bed'"):
        _task_counts("clean_bd=2")


def test_inverting_the_decoder_beats_the_encoders_next_frame():
    """invert_numpy: a grid latent whose decoded next frame is nearer the reference than the encoder's."""
    from omega0.sim.codec import g1_joint_limits, synthetic_motion, windows_from_motion

    codec = MotionCodec.load_default()
    rng, limits = np.random.default_rng(424243), g1_joint_limits()  # held out, as above
    ref, pro = windows_from_motion(synthetic_motion(rng, 120, limits), codec.config.window, rng, far_fraction=0.0)
    enc_err, inv_err = [], []
    for r, p in zip(ref[::8], pro[::8], strict=True):
        z_enc, z_inv = codec.encode_numpy(r, p), codec.invert_numpy(r, p)
        assert z_inv.shape == (LATENT_DIM,) and z_inv.dtype == np.float32
        assert np.allclose(z_inv, np.round((z_inv + 1) * 15.5) / 15.5 - 1, atol=1e-6)  # on the FSQ grid
        assert np.array_equal(z_inv, codec.invert_numpy(r, p))  # deterministic
        assert np.array_equal(codec.invert_numpy(r, p, iterations=0), z_enc)
        enc_err.append(np.abs(codec.decode_numpy(z_enc, p) - r[0])[:29].mean())
        inv_err.append(np.abs(codec.decode_numpy(z_inv, p) - r[0])[:29].mean())
    # measured on these 15 windows: 0.0091 rad (encoder) against 0.0028 rad (inverted)
    assert np.mean(inv_err) < 0.6 * np.mean(enc_err)
    with pytest.raises(ValueError, match="iterations"):
        codec.invert_numpy(ref[0], pro[0], iterations=-1)
    with pytest.raises(ValueError, match="reference window"):
        codec.invert_numpy(ref[0][:5], pro[0])


def test_expert_action_takes_the_experts_latent_source():
    """The recorded latent is the encoder's unless the expert (or the caller) asks for the inversion."""
    from types import SimpleNamespace

    from omega0.sim.codec import g1_joint_limits, synthetic_motion, windows_from_motion
    from omega0.sim.episode import expert_action
    from omega0.sim.types import WholeBodyTarget

    codec = MotionCodec.load_default()
    rng = np.random.default_rng(5)
    ref, pro = windows_from_motion(synthetic_motion(rng, 60, g1_joint_limits()), codec.config.window, rng,
                                   far_fraction=0.0)
    targets = [WholeBodyTarget.from_vector(np.concatenate([f, [0.0, 0.0]]).astype(np.float64)) for f in ref[0]]
    world = SimpleNamespace(proprio=lambda: pro[0])
    expert = SimpleNamespace(reference=lambda w: targets)
    assert np.array_equal(expert_action(expert, world, codec).latent, codec.encode_numpy(ref[0], pro[0]))
    expert.latent_source = "invert"
    assert np.array_equal(expert_action(expert, world, codec).latent, codec.invert_numpy(ref[0], pro[0]))
    assert np.array_equal(expert_action(expert, world, codec, "encode").latent, codec.encode_numpy(ref[0], pro[0]))
    with pytest.raises(ValueError, match="latent_source"):
        expert_action(expert, world, codec, "decode")
