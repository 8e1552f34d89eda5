"""Frozen T5 text encoder with per-instruction caching.

Instructions are encoded once and kept in memory (an instruction is fixed for an episode,
paper App. B.1); the cache keeps the `cache_size` most recently used ones, so a server fed
endless distinct task strings stays bounded. Real weights load from a local dir with the T5
tokenizer files; the tiny and random-init configurations use a byte-level tokenizer built
offline with the ``tokenizers`` library (every UTF-8 byte is one token, then ``</s>``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from omega0.models.backbone_utils import fingerprint, freeze, require_files, stable_config


@dataclass(frozen=True)
class T5Config:
    path: str | None = None
    d_model: int = 64
    d_ff: int = 128
    num_layers: int = 2
    num_heads: int = 4
    d_kv: int = 16
    max_length: int = 32  # instructions are truncated to this many tokens
    vocab_size: int = 0  # random-init only: embedding rows (0 = the byte tokenizer's 259)

    def __post_init__(self) -> None:
        if self.max_length < 2:
            raise ValueError("T5Config.max_length must be >= 2")


def byte_tokenizer():
    """A byte-level tokenizer built offline: <pad>=0, </s>=1, <unk>=2, then the 256 byte symbols."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors  # lazy: only where text is tokenized
    from transformers import PreTrainedTokenizerFast  # lazy: transformers is slow to import

    alphabet = pre_tokenizers.ByteLevel.alphabet()
    vocab = {"<pad>": 0, "</s>": 1, "<unk>": 2}
    for ch in sorted(alphabet):
        vocab[ch] = len(vocab)
    tok = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)
    tok.decoder = decoders.ByteLevel()
    tok.post_processor = processors.TemplateProcessing(single="$A </s>", special_tokens=[("</s>", 1)])
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>")


class T5TextEncoder(nn.Module):
    """list[str] -> features (B, L, D) and mask (B, L) bool (True = real token)."""

    def __init__(self, model, tokenizer, config: T5Config, cache_size: int = 4096) -> None:
        super().__init__()
        if cache_size < 1:
            raise ValueError(f"T5TextEncoder cache_size must be >= 1, got {cache_size}")
        self.model = freeze(model)
        self.tokenizer = tokenizer
        self.config = config
        self.dim = model.config.d_model
        self.cache_size = cache_size
        self._cache: OrderedDict[str, torch.Tensor] = OrderedDict()  # least recently used first
        vocab = sorted(tokenizer.get_vocab().items())
        self._meta = {"class": "T5EncoderModel", "config": stable_config(model.config.to_dict()), "vocab": vocab,
                      "max_length": config.max_length}

    @classmethod
    def build(cls, config: T5Config) -> T5TextEncoder:
        from transformers import T5Config as HFT5Config  # lazy: transformers is slow to import
        from transformers import T5EncoderModel  # lazy: transformers is slow to import

        if config.path is not None:
            return cls.from_pretrained(config.path, config)
        tok = byte_tokenizer()
        hf = HFT5Config(vocab_size=max(len(tok), config.vocab_size), d_model=config.d_model, d_ff=config.d_ff,
                        d_kv=config.d_kv, num_layers=config.num_layers, num_heads=config.num_heads,
                        feed_forward_proj="gated-gelu", pad_token_id=0, eos_token_id=1, decoder_start_token_id=0)
        return cls(T5EncoderModel(hf), tok, config)

    @classmethod
    def from_pretrained(cls, local_dir: str | Path, config: T5Config | None = None) -> T5TextEncoder:
        from transformers import AutoTokenizer, T5EncoderModel  # lazy: transformers is slow to import

        root = require_files(local_dir, "T5 encoder", ("config.json",),
                             ("model.safetensors", "model.safetensors.index.json"),
                             ("tokenizer.json", "spiece.model"))
        model = T5EncoderModel.from_pretrained(str(root), local_files_only=True)
        tok = AutoTokenizer.from_pretrained(str(root), local_files_only=True)
        hf = model.config
        cfg = T5Config(path=str(root), d_model=hf.d_model, d_ff=hf.d_ff, num_layers=hf.num_layers,
                       num_heads=hf.num_heads, d_kv=hf.d_kv, max_length=(config or T5Config()).max_length)
        return cls(model, tok, cfg)

    @classmethod
    def tiny(cls) -> T5TextEncoder:
        return cls.build(T5Config(d_model=32, d_ff=64, num_layers=1, num_heads=2, d_kv=16, max_length=24))

    def train(self, mode: bool = True):
        return super().train(False)

    def clear_cache(self) -> None:
        self._cache.clear()

    @torch.no_grad()
    def encode_one(self, text: str) -> torch.Tensor:
        """(L_i, D) features of one instruction, from the in-memory cache when seen before."""
        if not isinstance(text, str):
            raise TypeError(f"instruction must be a str, got {type(text).__name__}")
        hit = self._cache.get(text)
        if hit is not None:
            self._cache.move_to_end(text)
            if hit.is_inference() and not torch.is_inference_mode_enabled():
                hit = hit.clone()  # made under inference_mode (e.g. by an executor); autograd may need it
                self._cache[text] = hit
            return hit
        ids = self.tokenizer(text, truncation=True, max_length=self.config.max_length, return_tensors="pt")
        dev = next(self.model.parameters()).device
        out = self.model(input_ids=ids["input_ids"].to(dev))  # one unpadded sequence: no attention mask needed
        feats = out.last_hidden_state[0].float()  # (L_i, D)
        self._cache[text] = feats
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return feats

    def forward(self, texts: list[str] | str) -> tuple[torch.Tensor, torch.Tensor]:
        if isinstance(texts, str):
            texts = [texts]
        feats = [self.encode_one(t) for t in texts]
        L = max(f.shape[0] for f in feats)
        out = feats[0].new_zeros(len(feats), L, self.dim)
        mask = torch.zeros(len(feats), L, dtype=torch.bool, device=out.device)
        for i, f in enumerate(feats):
            out[i, : f.shape[0]] = f
            mask[i, : f.shape[0]] = True
        return out, mask

    def fingerprint(self) -> str:
        return fingerprint(self.model, self._meta)
