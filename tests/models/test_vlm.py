"""The Stage-1 whole-body action VLM on a tiny offline Qwen3-VL."""

import json

import numpy as np
import pytest
import torch

from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO
from omega0.embodiment import ACTION_DIM
from omega0.models.vlm import ActionVLM, get_vlm_config
from omega0.models.vlm_processor import ACTION_END, ACTION_START, IGNORE_INDEX, VIEW_TOKENS, action_token
from omega0.tokenizer import FastTokenizer, FastTokenizerConfig
from omega0.tokenizer.synthetic import smooth_chunks

H = 8
B = 4
TASKS = ["pick up the red cup", "walk to the door", "open the fridge", "wave with the left hand"]


@pytest.fixture(scope="module")
def fast():
    chunks = smooth_chunks(200, H, rng=np.random.default_rng(0))
    return FastTokenizer.fit(chunks, FastTokenizerConfig(horizon=H, scale=4.0, vocab_size=256))


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(3)
    colors = np.array([[220, 30, 30], [30, 220, 30], [30, 30, 220], [200, 200, 40]], dtype=np.uint8)
    imgs = np.clip(colors[:, None, None, :] + rng.integers(-20, 20, (B, 64, 64, 3)), 0, 255).astype(np.uint8)
    return {
        IMAGE_EGO: torch.from_numpy(imgs),
        "task": list(TASKS),
        ACTION: torch.from_numpy(smooth_chunks(B, H, rng=np.random.default_rng(5))),
    }


@pytest.fixture(scope="module")
def trained(fast, data):
    torch.manual_seed(0)
    vlm = ActionVLM.tiny(fast)
    opt = torch.optim.AdamW([p for p in vlm.parameters() if p.requires_grad], lr=3e-3)
    losses = []
    for _ in range(40):
        loss, metrics = vlm.compute_loss(data)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(metrics["loss_vlm"])
    return vlm, losses


@pytest.mark.slow
def test_tokens_are_added_and_embeddings_resized(trained, fast):
    vlm, _ = trained
    vocab = vlm.text_tokenizer.get_vocab()
    for tok in [action_token(0), action_token(fast.vocab_size - 1), ACTION_START, ACTION_END, *VIEW_TOKENS]:
        assert tok in vocab
    assert vlm.backbone.get_input_embeddings().num_embeddings >= len(vlm.text_tokenizer)
    assert list(vlm.ids.action_ids) == list(range(vlm.ids.action_offset, vlm.ids.action_offset + fast.vocab_size))


def test_prompt_layout_and_loss_mask(trained, data, fast):
    vlm, _ = trained
    targets = fast.encode(data[ACTION].numpy())
    view = torch.tensor([0, 1, 0, 2])
    batch = vlm.processor(view, data[IMAGE_EGO], data["task"], targets=targets)
    ids, labels, mask = batch["input_ids"], batch["labels"], batch["attention_mask"]
    n_img = (64 // 32) ** 2
    for i in range(B):
        row = ids[i, mask[i].bool()].tolist()
        assert row[0] == vlm.ids.view[int(view[i])]
        assert row[1] == vlm.ids.vision_start and row[2 : 2 + n_img] == [vlm.ids.image_pad] * n_img
        target = [vlm.ids.action_start, *[vlm.ids.action_offset + t for t in targets[i]], vlm.ids.action_end]
        assert row[-len(target) :] == target
        assert row[-len(target) - vlm.num_prefix_tokens : -len(target)] == list(vlm.ids.feature)
        lab = labels[i, mask[i].bool()].tolist()
        assert lab[-len(target) :] == target and set(lab[: -len(target)]) == {IGNORE_INDEX}
    assert (labels[~mask.bool()] == IGNORE_INDEX).all()
    assert torch.equal(batch["mm_token_type_ids"].bool(), ids == vlm.ids.image_pad)


def test_loss_falls_in_a_few_dozen_steps(trained):
    _, losses = trained
    assert np.isfinite(losses).all()
    assert losses[-1] < 0.5 * losses[0], losses


def test_constrained_generation_yields_action_tokens_and_a_valid_chunk(trained, data, fast):
    vlm, _ = trained
    view = torch.zeros(B, dtype=torch.long)
    pred = vlm.generate_actions(view, data[IMAGE_EGO], data["task"], max_new_tokens=120)
    assert pred.chunks.shape == (B, H, ACTION_DIM) and torch.isfinite(pred.chunks).all()
    assert pred.malformed.shape == (B,) and pred.malformed.dtype == torch.bool
    assert all(0 <= t < fast.vocab_size for row in pred.tokens for t in row)
    for i in range(B):
        chunk, bad = fast.decode(pred.tokens[i])
        np.testing.assert_allclose(pred.chunks[i].numpy(), chunk)
        assert bool(pred.malformed[i]) >= bad

    # The cached, M-RoPE-positioned generation equals a full re-forward's constrained argmax.
    inputs = vlm._inputs(view[:1], data[IMAGE_EGO][:1], data["task"][:1], add_action_start=True)
    gen = [vlm.ids.action_offset + t for t in pred.tokens[0][:30]]
    full = torch.cat([inputs["input_ids"], torch.tensor([gen])], 1)
    inputs.update(input_ids=full, attention_mask=torch.ones_like(full),
                  mm_token_type_ids=(full == vlm.ids.image_pad).int())
    with torch.no_grad():
        logits = vlm.backbone(**inputs).logits[0]  # (L, V)
    allowed = torch.tensor([*vlm.ids.action_ids, vlm.ids.action_end])
    start = inputs["input_ids"].shape[1] - len(gen) - 1
    greedy = allowed[logits[start : start + len(gen), allowed].argmax(-1)].tolist()
    assert greedy == gen

    torch.manual_seed(0)
    sampled = vlm.generate_actions(view[:2], data[IMAGE_EGO][:2], data["task"][:2], max_new_tokens=20, do_sample=True)
    assert all(0 <= t < fast.vocab_size for row in sampled.tokens for t in row)
    assert sampled.chunks.shape == (2, H, ACTION_DIM)

    metrics = vlm.evaluate_actions(data, max_new_tokens=120)
    assert set(metrics) == {"action_l1", "malformed_rate"}
    assert 0 <= metrics["malformed_rate"] <= 1 and np.isfinite(metrics["action_l1"])


def test_trained_generation_reproduces_a_training_chunk_better_than_untrained(trained, data, fast):
    vlm, _ = trained
    fresh = ActionVLM.tiny(fast, seed=1)
    view = torch.zeros(B, dtype=torch.long)
    errs = []
    for model in (vlm, fresh):
        pred = model.generate_actions(view, data[IMAGE_EGO], data["task"], max_new_tokens=120)
        errs.append(float((pred.chunks - data[ACTION]).abs().mean()))
    assert errs[0] < errs[1], errs


def test_features_have_a_stable_shape_and_do_not_depend_on_the_batch(trained, data):
    vlm, _ = trained
    view = torch.tensor([0, 1, 0, 1])
    f = vlm.features(view, data[IMAGE_EGO], data["task"])
    assert f.shape == (B, vlm.num_prefix_tokens, vlm.feature_dim) and f.dtype == torch.float32
    assert torch.isfinite(f).all()
    again = vlm.features(view, data[IMAGE_EGO], data["task"])
    assert torch.equal(f, again)
    one = vlm.features(view[1:2], data[IMAGE_EGO][1:2], data["task"][1:2])
    torch.testing.assert_close(one[0], f[1], atol=1e-5, rtol=1e-5)
    # The view token changes the features; a different-size image still gives N rows.
    other_view = vlm.features(torch.tensor([1]), data[IMAGE_EGO][:1], data["task"][:1])
    assert not torch.allclose(other_view[0], f[0])
    big = torch.zeros(1, 96, 128, 3, dtype=torch.uint8)
    assert vlm.features(torch.tensor([0]), big, ["stand still"]).shape == (1, vlm.num_prefix_tokens, vlm.feature_dim)
    depth = (torch.full((2, 64, 64), 1500, dtype=torch.int32).to(torch.uint16) if hasattr(torch, "uint16")
             else np.full((2, 64, 64), 1500, np.uint16))
    assert vlm.features(torch.tensor([2, 2]), depth, ["a", "b"]).shape == (2, vlm.num_prefix_tokens, vlm.feature_dim)


def test_batch_views_from_dataset_keys(trained, data):
    vlm, _ = trained
    batch = {IMAGE_EGO: data[IMAGE_EGO], IMAGE_EXO: 255 - data[IMAGE_EGO], "task": TASKS,
             "index": torch.tensor([4, 5, 6, 7])}
    view, images, tasks = vlm.batch_views(batch)
    assert view.tolist() == [0, 1, 0, 1]
    assert torch.equal(images[1], batch[IMAGE_EXO][1]) and torch.equal(images[2], batch[IMAGE_EGO][2])
    view, _, _ = vlm.batch_views({**batch, "view": torch.tensor([1, 1, 0, 0])})
    assert view.tolist() == [1, 1, 0, 0]
    with pytest.raises(KeyError, match="views"):
        vlm.batch_views({**batch, "view": torch.tensor([2, 2, 2, 2])})
    with pytest.raises(KeyError, match="no image"):
        vlm.batch_views({"task": TASKS})
    assert vlm.batch_views({DEPTH_EXO: torch.zeros(2, 8, 8), "task": "x"})[0].tolist() == [2, 2]


def test_save_load_round_trip_and_fingerprint(trained, data, tmp_path):
    vlm, _ = trained
    d = vlm.save_pretrained(tmp_path / "stage1")
    back = ActionVLM.from_pretrained(d)
    assert back.fingerprint() == vlm.fingerprint()
    # still tied
    assert back.backbone.lm_head.weight.data_ptr() == back.backbone.get_input_embeddings().weight.data_ptr()
    view = torch.zeros(2, dtype=torch.long)
    torch.testing.assert_close(back.features(view, data[IMAGE_EGO][:2], TASKS[:2]),
                               vlm.features(view, data[IMAGE_EGO][:2], TASKS[:2]))
    assert back.compute_loss(data)[0].item() == pytest.approx(vlm.compute_loss(data)[0].item(), rel=1e-5)
    # The fingerprint follows the weights.
    with torch.no_grad():
        back.backbone.lm_head.weight[0, 0] += 1.0
    assert back.fingerprint() != vlm.fingerprint()
    meta = json.loads((d / "vlm_config.json").read_text())
    assert meta["config"]["feature_tokens"] == vlm.num_prefix_tokens


def test_from_pretrained_names_the_missing_file(tmp_path, fast):
    (tmp_path / "qwen").mkdir()
    (tmp_path / "qwen" / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        ActionVLM.from_pretrained(tmp_path / "qwen", fast_tokenizer=fast)
    with pytest.raises(ValueError, match="fast_tokenizer"):
        ActionVLM.from_pretrained(tmp_path / "qwen")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ActionVLM.from_pretrained(tmp_path / "nope")


def test_lora_trains_only_adapters_and_new_token_rows(fast, data):
    import peft  # noqa: F401 (pinned in the lora extra: missing, it fails)
    vlm = ActionVLM.tiny(fast, lora_rank=4)
    names = vlm.trainable_parameter_names()
    assert names and all("lora_" in n or "trainable_tokens" in n for n in names), names
    assert any("trainable_tokens" in n for n in names)
    frozen = {n: p.detach().clone() for n, p in vlm.named_parameters() if not p.requires_grad}
    opt = torch.optim.AdamW([p for p in vlm.parameters() if p.requires_grad], lr=1e-2)
    first = None
    for _ in range(5):
        loss, _ = vlm.compute_loss(data)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < first
    assert all(torch.equal(p, frozen[n]) for n, p in vlm.named_parameters() if n in frozen)


def test_check_norm_stats(trained):
    from omega0.data import NormStats

    vlm, _ = trained
    stats = NormStats.from_arrays(np.zeros((4, 49)), np.random.default_rng(0).normal(size=(4, 66)), "g1_dex3")
    vlm.check_norm_stats(stats)  # the test tokenizer records no stats: nothing to compare
    vlm.fast.norm_stats_fingerprint = "0" * 64
    try:
        with pytest.raises(ValueError, match="NormStats"):
            vlm.check_norm_stats(stats)
    finally:
        vlm.fast.norm_stats_fingerprint = None


def test_presets_and_config_validation():
    assert get_vlm_config("full").dtype == "bfloat16"
    assert get_vlm_config("full_lora").lora_rank > 0
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        get_vlm_config("tinny")
    with pytest.raises(ValueError, match="image_size"):
        get_vlm_config("tiny", image_size=50)


def test_from_a_local_qwen3_vl_dir_resizes_and_trains_with_lora(tmp_path, fast, data):
    """A stand-in for the Qwen3-VL-2B dir: a tiny untied Qwen3-VL saved with its tokenizer and
    preprocessor files (no action tokens yet): loading adds them, resizes, and LoRA trains."""
    from omega0.models.vlm_backbone import tiny_backbone
    from omega0.models.vlm_processor import build_image_processor, build_tiny_text_tokenizer

    tok = build_tiny_text_tokenizer()
    cfg = get_vlm_config("tiny")
    base = tiny_backbone(cfg, tok)
    base.config.tie_word_embeddings = False
    base = type(base)(base.config)
    assert base.lm_head.weight.data_ptr() != base.get_input_embeddings().weight.data_ptr()
    qwen = tmp_path / "Qwen3-VL-tiny"
    base.save_pretrained(qwen)
    tok.save_pretrained(qwen)
    build_image_processor(64).save_pretrained(qwen)
    vlm = ActionVLM.from_pretrained(qwen, fast_tokenizer=fast, config=get_vlm_config("tiny", lora_rank=4))
    assert vlm.config.backbone_dir == str(qwen)
    assert vlm.backbone.config.text_config.vocab_size >= len(vlm.text_tokenizer) > len(tok)
    names = vlm.trainable_parameter_names()
    assert any(n.startswith("backbone.lm_head") for n in names)  # untied head: new rows train
    loss, metrics = vlm.compute_loss(data)
    loss.backward()
    assert np.isfinite(metrics["loss_vlm"])
    back = ActionVLM.from_pretrained(vlm.save_pretrained(tmp_path / "ckpt"))
    assert back.fingerprint() == vlm.fingerprint()


def test_bfloat16_backbone_runs(fast, data):
    vlm = ActionVLM.tiny(fast, dtype="bfloat16")
    assert next(vlm.backbone.parameters()).dtype == torch.bfloat16
    loss, _ = vlm.compute_loss(data)
    assert torch.isfinite(loss)
    f = vlm.features(torch.zeros(2, dtype=torch.long), data[IMAGE_EGO][:2], TASKS[:2])
    assert f.dtype == torch.float32 and f.shape == (2, vlm.num_prefix_tokens, vlm.feature_dim)
    pred = vlm.generate_actions(torch.zeros(1, dtype=torch.long), data[IMAGE_EGO][:1], TASKS[:1], max_new_tokens=8)
    assert pred.chunks.shape == (1, H, ACTION_DIM)


def test_a_stage1_checkpoint_serves_as_the_policy_vlm_prefix(trained, data, tmp_path):
    """The contract with omega0.models.prefix_adapter: a saved ActionVLM is a frozen prefix source."""
    from omega0.models.prefix_adapter import VLMPrefix

    vlm, _ = trained
    d = vlm.save_pretrained(tmp_path / "stage1")
    prefix = VLMPrefix.from_pretrained(d)
    assert (prefix.dim, prefix.tokens) == (vlm.feature_dim, vlm.num_prefix_tokens)
    view = torch.tensor([0, 1])
    out = prefix(view, data[IMAGE_EGO][:2], TASKS[:2])
    torch.testing.assert_close(out, vlm.features(view, data[IMAGE_EGO][:2], TASKS[:2]))
    assert not any(p.requires_grad for p in prefix.parameters())
