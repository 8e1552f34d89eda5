import numpy as np
import pytest
import torch

from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.data.normalize import NormStats
from omega0.models import Omega0Policy, get_config

from model_fixtures import EMB, make_policy, raw_batch, raw_observation


def test_tiny_shapes_loss_and_sample(norm_stats):
    policy = make_policy(norm_stats)
    batch = raw_batch()
    loss, metrics = policy.compute_loss(batch)
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert {"loss", "loss_rtc", "loss_video", "rtc_prefix_mean"} <= set(metrics)
    loss.backward()
    assert all(p.grad is None for p in policy.encoders.parameters())
    assert policy.predictor.motion_queries.grad is not None and policy.dit.inp.weight.grad is not None
    feats = policy.encode_observation(batch, future=True)
    assert feats["features.image"].shape == (2, 4, 32)
    assert feats["features.vlm"].shape == (2, 4, 32)
    assert feats["features.future"].shape == (2, 16, 2, 4, 4) and feats["features.future_mask"].shape == (2, 2)
    assert feats["features.text"].shape[:2] == feats["features.text_mask"].shape
    actions = policy.sample_actions(raw_observation(B=3))
    assert actions.shape == (3, 25, EMB.action_dim) and torch.isfinite(actions).all()


def test_sim_preset_shapes(norm_stats):
    policy = make_policy(norm_stats, "sim")
    batch = raw_batch(B=1, size=96)
    feats = policy.encode_observation(batch, future=True)
    assert feats["features.image"].shape == (1, 36, 96)
    assert feats["features.future"].shape == (1, 16, 2, 12, 12)
    assert "features.vlm" not in feats  # the sim preset runs without the VLM prefix (see its config)
    loss, _ = policy.compute_loss(batch)
    assert torch.isfinite(loss)
    assert policy.sample_actions(raw_observation(size=96), steps=2).shape == (1, 25, 66)


@pytest.mark.slow
def test_full_preset_shapes_on_meta():
    from omega0.models.summary import ShapeOnlyVLM, _MetaNormStats

    cfg = get_config("full")
    with torch.device("meta"):
        policy = Omega0Policy(cfg, _MetaNormStats("g1_dex3"), vlm=ShapeOnlyVLM(2048, 64))
        img = torch.zeros(1, 256, 256, 3, dtype=torch.uint8)
        feats = policy.encode_observation({IMAGE_EGO: img, TASK: ["pick the apple"], STATE: torch.zeros(1, 49)})
        assert feats["features.image"].shape == (1, 256, 1024)
        assert feats["features.vlm"].shape == (1, 64, 2048)
        assert feats["features.text"].shape[-1] == 768
        z, m = policy.encoders.future(img, torch.zeros(1, 8, 256, 256, 3, dtype=torch.uint8))
        assert z.shape == (1, 16, 2, 32, 32) and m.shape == (1, 2)
        feats["features.future"] = z
        h_m, pred = policy.predictor(feats["features.image"], feats["features.text"], feats["features.text_mask"],
                                     feats["view"], feats["features.vlm"])
        assert h_m.shape == (1, 25, 1024) and pred.shape == (1, 16, 2, 32, 32)
        cond, cmask, pooled, _ = policy.condition(feats, torch.zeros(1, 49))
        x0 = policy.dit(torch.zeros(1, 25, 66), torch.zeros(1, dtype=torch.long), torch.zeros(1, 25, dtype=torch.bool),
                        cond, cmask, pooled)
        assert x0.shape == (1, 25, 66)


def test_precomputed_features_give_the_same_loss_as_raw_keys(norm_stats):
    policy = make_policy(norm_stats)
    batch = raw_batch()
    feats = policy.encode_observation(batch, future=True)
    cached = {k: v for k, v in batch.items() if not k.startswith(("observation.images", "future.observation"))}
    cached.pop(TASK)
    cached.update(feats)
    torch.manual_seed(5)
    a, _ = policy.compute_loss(batch)
    torch.manual_seed(5)
    b, _ = policy.compute_loss(cached)
    assert torch.equal(a, b)


def test_zero_gradient_through_rtc_prefix_frames(norm_stats):
    policy = make_policy(norm_stats)
    batch = raw_batch()
    batch["rtc_prefix_len"] = torch.tensor([0, 5])
    outs = []

    def keep(module, inputs, output):
        output.retain_grad()
        outs.append(output)

    policy.dit.register_forward_hook(keep)
    # give the DiT non-zero weights so the output depends on its input
    torch.nn.init.normal_(policy.dit.out.weight, std=0.1)
    loss, metrics = policy.compute_loss(batch)
    loss.backward()
    g = outs[0].grad
    assert torch.equal(g[1, :5], torch.zeros_like(g[1, :5]))
    assert (g[1, 5:].abs().sum(-1) > 0).all() and (g[0].abs().sum(-1) > 0).all()
    assert metrics["rtc_prefix_mean"] == 2.5
    # the network is told which frames are clean and sees them un-noised
    seen = []
    policy.dit.register_forward_pre_hook(lambda m, args: seen.append(args))
    policy.compute_loss(batch)
    z_t, _, clean = seen[0][:3]
    assert clean[1, :5].all() and not clean[1, 5:].any() and not clean[0].any()
    assert torch.equal(z_t[1, :5], batch[ACTION][1, :5])


def test_action_padding_is_masked_from_the_loss(norm_stats):
    policy = make_policy(norm_stats, use_rtc=False)
    torch.nn.init.normal_(policy.dit.out.weight, std=0.1)
    batch = raw_batch()
    batch["action_is_pad"][:, 20:] = True
    torch.manual_seed(1)
    a, _ = policy.compute_loss(batch)
    batch[ACTION][:, 20:] += 50.0  # padded frames: anything
    torch.manual_seed(1)
    b, _ = policy.compute_loss(batch)
    assert torch.allclose(a, b, rtol=1e-5)


def test_rtc_prefix_reproduced_bit_exactly_and_sampling_deterministic(norm_stats):
    policy = make_policy(norm_stats)
    torch.nn.init.normal_(policy.dit.out.weight, std=0.1)
    obs = raw_observation(B=2)
    noise = torch.randn(2, 25, 66)
    prefix = torch.randn(2, 6, 66)
    a = policy.sample_actions(obs, prefix=prefix, noise=noise)
    b = policy.sample_actions(obs, prefix=prefix, noise=noise)
    assert torch.equal(a, b)
    assert torch.equal(a[:, :6], prefix)
    c = policy.sample_actions(obs, noise=noise)
    assert not torch.equal(c[:, :6], prefix)


def test_encoders_and_predictor_run_once_dit_per_step(norm_stats):
    policy = make_policy(norm_stats)
    counts = {}
    for name, mod in [("image", policy.encoders.vjepa), ("vlm", policy.encoders.vlm_prefix),
                      ("predictor", policy.predictor), ("fusion", policy.fusion), ("dit", policy.dit),
                      ("text", policy.encoders.text_encoder.model)]:
        counts[name] = 0
        mod.register_forward_hook(lambda *a, _n=name: counts.__setitem__(_n, counts[_n] + 1))
    for steps in (5, 10):
        for k in counts:
            counts[k] = 0
        policy.sample_actions(raw_observation(B=2), steps=steps)
        assert counts["dit"] == steps
        assert counts["image"] == counts["vlm"] == counts["predictor"] == counts["fusion"] == 1
    assert counts["text"] == 0  # instructions seen before come from the cache
    assert policy.config.diffusion.sample_steps == 10


def test_unbatched_numpy_observation(norm_stats):
    policy = make_policy(norm_stats)
    obs = raw_observation(B=1)
    single = {IMAGE_EGO: obs[IMAGE_EGO][0].numpy(), STATE: obs[STATE][0].numpy(), TASK: obs[TASK][0]}
    noise = torch.randn(1, 25, 66)
    assert torch.equal(policy.sample_actions(single, noise=noise), policy.sample_actions(obs, noise=noise))


def test_sampling_temperature_is_the_checkpoints(norm_stats, tmp_path):
    cold = make_policy(norm_stats, **{"diffusion.sample_noise_scale": 0.0})
    obs = raw_observation(B=1)
    torch.manual_seed(1)
    a = cold.sample_actions(obs)
    torch.manual_seed(2)
    b = cold.sample_actions(obs)
    assert torch.equal(a, b)  # temperature 0: no randomness left
    assert torch.equal(a, cold.sample_actions(obs, noise=torch.zeros(1, 25, 66)))
    cold.save_pretrained(tmp_path / "cold")
    assert Omega0Policy.from_pretrained(tmp_path / "cold").sample_noise_scale == 0.0
    assert make_policy(norm_stats).sample_noise_scale == 1.0
    with pytest.raises(ValueError, match="sample_noise_scale"):
        get_config("tiny", **{"diffusion.sample_noise_scale": -0.5})


def test_the_state_reaches_the_state_encoder_normalized_once(norm_stats):
    policy = make_policy(norm_stats)
    for p in policy.state_encoder.parameters():
        torch.nn.init.normal_(p, std=0.5)
    torch.nn.init.normal_(policy.dit.out.weight, std=0.1)
    seen = []
    policy.state_encoder.register_forward_pre_hook(lambda m, a: seen.append(a[0]))
    obs = raw_observation()
    expected = torch.as_tensor(norm_stats.normalize_state(obs[STATE]))
    policy.sample_actions(dict(obs, **{STATE: expected}), steps=1)  # the caller (the executor) normalizes
    assert torch.allclose(seen[0], expected.float())


@pytest.mark.slow
def test_ablations_remove_what_they_say(norm_stats):
    full = make_policy(norm_stats)
    n_full = sum(p.numel() for p in full.parameters())

    p = make_policy(norm_stats, use_state=False)
    assert p.state_encoder is None
    loss, _ = p.compute_loss({k: v for k, v in raw_batch().items() if k != STATE})
    assert torch.isfinite(loss)

    p = make_policy(norm_stats, use_vlm_prefix=False)
    assert p.encoders.vlm_prefix is None and p.predictor.vlm_proj is None
    assert "features.vlm" not in p.encode_observation(raw_batch())

    p = make_policy(norm_stats, use_video_queries=False)
    for attr in ("video_queries", "video_self", "video_cross", "motion_video", "video_head"):
        assert not hasattr(p.predictor, attr)
    assert p.encoders.wan is None  # no Wan at all: nothing needs it
    b = {k: v for k, v in raw_batch().items() if not k.startswith("future")}
    loss, metrics = p.compute_loss(b)
    assert "loss_video" not in metrics and sum(q.numel() for q in p.parameters()) < n_full

    p = make_policy(norm_stats, use_rtc=False)
    seen = []
    p.dit.register_forward_pre_hook(lambda m, a: seen.append(a[2]))
    _, metrics = p.compute_loss(raw_batch())
    assert "loss_action" in metrics and "loss_rtc" not in metrics and not seen[0].any()

    p = make_policy(norm_stats, image_encoder="wan")
    assert p.encoders.vjepa is None and p.encoders.wan is not None
    assert p.encode_observation(raw_batch())["features.image"].shape == (2, 16, 16)
    assert torch.isfinite(p.compute_loss(raw_batch())[0])


def test_omni_view_mode_picks_the_view_per_task(norm_stats):
    p = make_policy(norm_stats, view_mode="omni")
    assert p.config.view_for_task("mop_floor") == IMAGE_EXO
    assert p.config.view_for_task("Mop the floor") == IMAGE_EXO
    assert p.config.view_for_task("wipe the table") == IMAGE_EGO
    batch = raw_batch(views=(IMAGE_EGO, IMAGE_EXO))
    batch[TASK] = ["mop the floor", "wipe the table"]
    feats = p.encode_observation(batch, future=True)
    assert feats["view"].tolist() == [1, 0]
    exo_only = p.encoders.image(batch[IMAGE_EXO][:1])
    assert torch.allclose(feats["features.image"][0], exo_only[0])
    assert torch.isfinite(p.compute_loss(batch)[0])
    ego = make_policy(norm_stats)
    assert ego.encode_observation(batch)["view"].tolist() == [0, 0]
    # what the runtime passes on (and a lazy simulator renders): the view the mode picks, alone
    assert p.image_keys("Mop the floor") == (IMAGE_EXO,) and p.image_keys("wipe the table") == (IMAGE_EGO,)
    assert ego.image_keys("Mop the floor") == (IMAGE_EGO,)


def test_depth_view_via_explicit_view_key(norm_stats):
    p = make_policy(norm_stats)
    obs = raw_observation()
    obs[DEPTH_EXO] = torch.from_numpy(np.random.default_rng(0).integers(0, 6000, (1, 32, 32)).astype(np.uint16))
    obs["view"] = torch.tensor([2])
    feats = p.encode_observation(obs)
    assert feats["view"].tolist() == [2] and feats["features.image"].shape == (1, 4, 32)


@pytest.mark.parametrize("view", [DEPTH_EXO, "exo_depth", 2, [2], torch.tensor([2.0]), torch.tensor([[2]]),
                                  torch.tensor([7])])
def test_view_is_a_long_index_tensor_only(norm_stats, view):
    obs = dict(raw_observation(), view=view)
    with pytest.raises(ValueError, match="view"):
        make_policy(norm_stats).encode_observation(obs)


def test_norm_stats_must_match_the_embodiment(norm_stats):
    rng = np.random.default_rng(0)
    inspire = NormStats.from_arrays(rng.normal(size=(50, 47)).astype(np.float32),
                                    rng.normal(size=(50, 66)).astype(np.float32), "g1_inspire")
    with pytest.raises(ValueError, match="g1_inspire"):
        Omega0Policy(get_config("tiny"), inspire)
    with pytest.raises(ValueError, match="norm_stats"):
        Omega0Policy(get_config("tiny"), None)


def test_config_presets_and_validation():
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        get_config("tinyy")
    with pytest.raises(ValueError, match="future_frames"):
        get_config("tiny", future_frames=6)
    with pytest.raises(ValueError, match="image_encoder"):
        get_config("tiny", image_encoder="clip")
    cfg = get_config("tiny", **{"dit.depth": 3, "encoders.t5.max_length": 16})
    assert cfg.dit.depth == 3 and cfg.encoders.t5.max_length == 16
    from omega0.models.config import Omega0Config

    assert Omega0Config.from_dict(cfg.to_dict()) == cfg


def test_with_the_stage1_action_vlm_as_prefix(norm_stats, tmp_path):
    from omega0.models import vlm as vlm_mod
    torch.manual_seed(0)
    vlm = vlm_mod.ActionVLM.tiny()
    torch.manual_seed(0)
    p = Omega0Policy(get_config("tiny", **{"encoders.vlm.source": "external"}), norm_stats, vlm=vlm)
    feats = p.encode_observation(raw_batch())
    assert feats["features.vlm"].shape == (2, vlm.num_prefix_tokens, vlm.feature_dim)
    assert torch.isfinite(p.compute_loss(raw_batch())[0])
    d = p.save_pretrained(tmp_path / "ckpt")  # the Stage-1 VLM is referenced, not copied
    from safetensors.torch import load_file

    assert not any(k.startswith("encoders.vlm_prefix.") for k in load_file(str(d / "model.safetensors")))
    from omega0.models import CheckpointError

    with pytest.raises(CheckpointError, match="needs the module"):
        Omega0Policy.from_pretrained(d)
    q = Omega0Policy.from_pretrained(d, vlm=vlm)
    noise = torch.randn(1, 25, 66)
    assert torch.equal(q.sample_actions(raw_observation(), noise=noise),
                       p.sample_actions(raw_observation(), noise=noise))
