"""Backbone helpers of the action VLM: the tiny offline Qwen3-VL, new-token init, LoRA."""

from __future__ import annotations

import torch


def tiny_backbone(config, text_tokenizer):
    """A random Qwen3-VL of the tiny sizes in `config` (an ActionVLMConfig), built offline.

    The parts transformers' Qwen3-VL needs: an mrope_section summing to head_dim / 2, a square
    num_position_embeddings, deepstack indexes inside the vision depth, the vision special ids.
    """
    from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration  # lazy: transformers is slow to import

    half = config.head_dim // 2
    hw = half * 5 // 16 or 1
    mrope = [half - 2 * hw, hw, hw]  # sums to head_dim / 2 (Qwen3-VL: [24, 20, 20] for 128)
    grid = config.image_size // config.patch_size
    vocab = text_tokenizer.get_vocab()
    cfg = Qwen3VLConfig(
        text_config=dict(
            vocab_size=len(text_tokenizer),
            hidden_size=config.text_hidden,
            intermediate_size=config.text_intermediate,
            num_hidden_layers=config.text_layers,
            num_attention_heads=config.text_heads,
            num_key_value_heads=config.text_kv_heads,
            head_dim=config.head_dim,
            max_position_embeddings=4096,
            rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": mrope,
                             "mrope_interleaved": True},
            pad_token_id=text_tokenizer.pad_token_id,
        ),
        vision_config=dict(
            depth=config.vision_depth,
            hidden_size=config.vision_hidden,
            intermediate_size=config.vision_intermediate,
            num_heads=config.vision_heads,
            patch_size=config.patch_size,
            spatial_merge_size=config.merge_size,
            temporal_patch_size=2,
            out_hidden_size=config.text_hidden,
            num_position_embeddings=grid * grid,  # square learned grid, resampled per image
            deepstack_visual_indexes=[config.vision_depth - 1],
        ),
        image_token_id=vocab["<|image_pad|>"],
        video_token_id=vocab["<|video_pad|>"],
        vision_start_token_id=vocab["<|vision_start|>"],
        vision_end_token_id=vocab["<|vision_end|>"],
        tie_word_embeddings=True,
    )
    with _seeded(config.seed):
        model = Qwen3VLForConditionalGeneration(cfg)
    return model.to(config.torch_dtype)


class _seeded:
    """Seed torch's global RNG inside the block and restore it after (deterministic tiny init)."""

    def __init__(self, seed: int) -> None:
        self.seed = seed

    def __enter__(self):
        self.state = torch.random.get_rng_state()
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        torch.random.set_rng_state(self.state)


@torch.no_grad()
def init_new_rows(backbone, new_ids: list[int]) -> None:
    """New token rows start at the mean of the existing rows plus small noise (input and output)."""
    idx = torch.tensor(new_ids, dtype=torch.long)
    old = torch.ones(backbone.get_input_embeddings().num_embeddings, dtype=torch.bool)
    old[idx] = False
    old = old.to(backbone.get_input_embeddings().weight.device)
    g = torch.Generator().manual_seed(0)
    mats = [backbone.get_input_embeddings().weight]
    out = backbone.get_output_embeddings()
    if out is not None and out.weight.data_ptr() != mats[0].data_ptr():
        mats.append(out.weight)
    for w in mats:
        base = w[old].float()
        noise = torch.randn(len(new_ids), w.shape[1], generator=g).to(base.device) * base.std(0, keepdim=True) * 0.5
        w[idx.to(w.device)] = (base.mean(0, keepdim=True) + noise).to(w.dtype)


def apply_lora(backbone, config, new_ids: list[int]) -> None:
    """LoRA on the language model's projections (in place); the new token rows stay trainable."""
    from peft import LoraConfig, get_peft_model  # lazy: the lora extra

    pattern = r".*language_model.*\.(" + "|".join(config.lora_targets) + r")$"
    token_rows = {"embed_tokens": list(new_ids)}
    out = backbone.get_output_embeddings()
    if out is not None and out.weight.data_ptr() != backbone.get_input_embeddings().weight.data_ptr():
        token_rows["lm_head"] = list(new_ids)  # untied head: its new rows train too
    lcfg = LoraConfig(r=config.lora_rank, lora_alpha=config.lora_alpha, lora_dropout=config.lora_dropout,
                      target_modules=pattern, trainable_token_indices=token_rows)
    get_peft_model(backbone, lcfg)  # injects the adapters into `backbone` in place
