import torch

from omega0.models.text_encoder import T5TextEncoder


def test_instruction_cache_is_bounded_and_least_recently_used_goes_first():
    base = T5TextEncoder.tiny()
    enc = T5TextEncoder(base.model, base.tokenizer, base.config, cache_size=3)
    first = enc.encode_one("a")
    for text in ("b", "c"):
        enc.encode_one(text)
    assert enc.encode_one("a") is first  # a hit, and now the most recently used
    for i in range(50):
        enc.encode_one(f"task {i}")
        assert len(enc._cache) <= 3
    assert list(enc._cache) == ["task 47", "task 48", "task 49"]
    torch.testing.assert_close(enc.encode_one("a"), first)  # re-encoded after eviction: same features
