import json

import numpy as np
import pytest

from omega0.embodiment import ACTION_DIM
from omega0.tokenizer import FastTokenizer, FastTokenizerConfig, dct_matrix, get_tokenizer_config
from omega0.tokenizer.synthetic import smooth_chunks

CFG = FastTokenizerConfig(horizon=25, scale=10.0, vocab_size=512)


@pytest.fixture(scope="module")
def fitted():
    chunks = smooth_chunks(300, horizon=25, rng=np.random.default_rng(0))
    return FastTokenizer.fit(chunks, CFG), chunks


def test_dct_matrix_is_orthonormal_dct2():
    from scipy import fft as scipy_fft
    m = dct_matrix(25)
    np.testing.assert_allclose(m @ m.T, np.eye(25), atol=1e-12)
    x = np.random.default_rng(1).normal(size=(25, 3))
    np.testing.assert_allclose(m @ x, scipy_fft.dct(x, axis=0, norm="ortho"), atol=1e-12)


def test_round_trip_on_smooth_held_out_chunks_within_bound(fitted):
    tok, _ = fitted
    held_out = smooth_chunks(200, horizon=25, rng=np.random.default_rng(7))
    ids = tok.encode(held_out)
    assert all(0 <= i < tok.vocab_size for seq in ids for i in seq)
    rec, malformed = tok.decode(ids)
    assert rec.shape == held_out.shape and rec.dtype == np.float32
    assert not malformed.any()
    l1 = float(np.abs(rec - held_out).mean())
    assert l1 <= 0.02, l1
    # Rounding error per DCT coefficient is at most 0.5 / scale; orthonormality bounds the L2 error.
    err = np.linalg.norm(rec.astype(np.float64) - held_out, axis=1)  # (B, D) over time
    assert err.max() <= 0.5 / CFG.scale * np.sqrt(CFG.horizon) + 1e-5
    # Compression: far fewer tokens than the 1,650 raw integers.
    assert np.mean([len(s) for s in ids]) < CFG.num_values / 3
    assert tok.l1(held_out) == pytest.approx(l1, rel=1e-5)


def test_single_chunk_api_matches_batch(fitted):
    tok, chunks = fitted
    one = tok.encode(chunks[3])
    assert one == tok.encode(chunks[3:4])[0]
    rec, bad = tok.decode(one)
    assert rec.shape == (25, ACTION_DIM) and bad is False
    np.testing.assert_allclose(rec, tok.decode([one])[0][0])


def test_larger_scale_is_more_accurate():
    chunks = smooth_chunks(150, horizon=25, rng=np.random.default_rng(2))
    l1 = [FastTokenizer.fit(chunks, FastTokenizerConfig(scale=s, vocab_size=1024)).l1(chunks) for s in (5.0, 20.0)]
    assert l1[1] < l1[0]


@pytest.mark.parametrize(
    "mutate",
    [
        lambda ids, v: ids[: len(ids) // 2],  # truncated
        lambda ids, v: [],  # empty
        lambda ids, v: ids + ids[:5],  # too many
        lambda ids, v: ids[:3] + [v + 7, -1] + ids[3:],  # unknown ids
        lambda ids, v: ["x", None],  # garbage
    ],
)
def test_malformed_sequences_decode_to_a_flagged_chunk(fitted, mutate):
    tok, chunks = fitted
    ids = tok.encode(chunks[0])
    rec, bad = tok.decode(mutate(list(ids), tok.vocab_size))
    assert bad is True
    assert rec.shape == (25, ACTION_DIM) and np.isfinite(rec).all()
    # In a batch, only the bad row is flagged.
    recs, flags = tok.decode([ids, mutate(list(ids), tok.vocab_size)])
    assert flags.tolist() == [False, True]
    assert recs.shape == (2, 25, ACTION_DIM)


def test_truncation_keeps_the_low_frequencies(fitted):
    tok, chunks = fitted
    ids = tok.encode(chunks[0])
    rec, bad = tok.decode(ids[: int(len(ids) * 0.8)])
    assert bad
    # Dropping the tail drops high frequencies: still much closer to the truth than zeros.
    assert np.abs(rec - chunks[0]).mean() < 0.5 * np.abs(chunks[0]).mean()


def test_out_of_range_values_clip_instead_of_failing(fitted):
    tok, chunks = fitted
    wild = chunks[:2] * 50.0
    rec, bad = tok.decode(tok.encode(wild))
    assert rec.shape == wild.shape and not bad.any()


def test_fit_is_deterministic(fitted):
    tok, chunks = fitted
    again = FastTokenizer.fit(chunks, CFG)
    assert again._bpe.to_str() == tok._bpe.to_str()
    assert (again.min_value, again.max_value) == (tok.min_value, tok.max_value)


def test_save_load_round_trip(tmp_path, fitted):
    tok, chunks = fitted
    tok.norm_stats_fingerprint = None
    d = tok.save(tmp_path / "fast")
    assert sorted(p.name for p in d.iterdir()) == ["config.json", "tokenizer.json"]
    back = FastTokenizer.load(d)
    assert back.config == tok.config and back.vocab_size == tok.vocab_size
    assert back.encode(chunks[:10]) == tok.encode(chunks[:10])
    np.testing.assert_array_equal(back.decode(tok.encode(chunks[:4]))[0], tok.decode(tok.encode(chunks[:4]))[0])


def test_load_errors_name_the_missing_or_bad_file(tmp_path, fitted):
    tok, _ = fitted
    d = tok.save(tmp_path / "fast")
    (d / "tokenizer.json").unlink()
    with pytest.raises(FileNotFoundError, match="tokenizer.json"):
        FastTokenizer.load(d)
    d = tok.save(tmp_path / "fast2")
    meta = json.loads((d / "config.json").read_text())
    meta["config"]["bogus"] = 1
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="bogus"):
        FastTokenizer.load(d)


def test_bad_input_is_a_clear_error():
    chunks = smooth_chunks(20, horizon=25)
    with pytest.raises(ValueError, match=r"\(B, 25, 66\)"):
        FastTokenizer.fit(chunks[:, :, :10], CFG)
    with pytest.raises(ValueError, match="vocab_size"):
        FastTokenizer.fit(chunks * 100, FastTokenizerConfig(vocab_size=64))
    bad = chunks.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        FastTokenizer.fit(bad, CFG)
    with pytest.raises(ValueError, match="scale"):
        FastTokenizerConfig(scale=0)


def test_presets_by_name():
    assert get_tokenizer_config("tiny").horizon == 8
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        get_tokenizer_config("tiyn")


def test_decode_never_raises_on_arbitrary_ids(fitted):
    import hypothesis
    st = hypothesis.strategies
    tok, chunks = fitted
    good = tok.encode(chunks[0])

    @hypothesis.settings(max_examples=60, deadline=None)
    @hypothesis.given(st.lists(st.integers(-3, tok.vocab_size + 3), max_size=3 * len(good)))
    def check(ids):
        rec, bad = tok.decode(ids)
        assert rec.shape == (25, ACTION_DIM) and np.isfinite(rec).all()
        if any(i < 0 or i >= tok.vocab_size for i in ids):
            assert bad

    check()
