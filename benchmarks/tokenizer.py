"""Whole-body FAST tokenizer benchmark: compression, L_tok and speed on one core.

Compares, on smooth synthetic whole-body-like chunks (25 x 66, normalized; see
omega0.tokenizer.synthetic for what that data is and is not):
  - raw: the 1,650 rounded DCT integers of a chunk, one token each (no BPE);
  - naive: 256 uniform bins per dimension per step (RT-2 / OpenVLA style), 1,650 tokens;
  - FAST at scales 5, 10, 20, 50 (BPE vocabulary 1024, larger where the alphabet needs it).
Speed is encode + decode chunks/s, batched, on one thread (TOKENIZERS_PARALLELISM=false).
Goals: encode + decode >= 2,000 chunks/s; L1 <= 0.02 at scale 10.

    python benchmarks/tokenizer.py [--json] [--fit N] [--test N] [--dataset DIR]
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

# One core: set before numpy / tokenizers start their thread pools.
os.environ["TOKENIZERS_PARALLELISM"] = "false"
pin_threads(1, blas=True)

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from omega0.tokenizer.fast import FastTokenizer, FastTokenizerConfig, quantized_range  # noqa: E402
from omega0.tokenizer.synthetic import smooth_chunks  # noqa: E402

SCALES = (5.0, 10.0, 20.0, 50.0)
DEFAULT_SCALE = 10.0
HORIZON = 25


def naive_bins(fit: np.ndarray, test: np.ndarray, bins: int = 256) -> dict:
    """Per-dimension uniform bins over the fit range; one token per value."""
    lo, hi = fit.min(axis=(0, 1)), fit.max(axis=(0, 1))  # (D,)
    width = np.maximum(hi - lo, 1e-8) / bins
    t0 = time.perf_counter()
    ids = np.clip(np.floor((test - lo) / width), 0, bins - 1).astype(np.int64)  # (B, H, D)
    rec = lo + (ids + 0.5) * width
    elapsed = time.perf_counter() - t0
    return {"tokens_per_chunk": float(ids[0].size), "l1": float(np.abs(rec - test).mean()),
            "chunks_per_s": len(test) / elapsed}


def fast_row(fit: np.ndarray, test: np.ndarray, scale: float, vocab: int, repeats: int = 3) -> dict:
    config = FastTokenizerConfig(horizon=HORIZON, scale=scale, vocab_size=vocab)
    lo, hi = quantized_range(fit, config)
    if hi - lo + 1 > vocab:  # the alphabet alone would not fit: grow the vocabulary, say so in the table
        vocab = int(2 ** np.ceil(np.log2((hi - lo + 1) * 1.5)))
        config = FastTokenizerConfig(horizon=HORIZON, scale=scale, vocab_size=vocab)
    t0 = time.perf_counter()
    tok = FastTokenizer.fit(fit, config)
    fit_s = time.perf_counter() - t0
    enc_s = dec_s = float("inf")
    for _ in range(repeats):  # best of a few runs: the machine is shared
        t0 = time.perf_counter()
        ids = tok.encode(test)
        t1 = time.perf_counter()
        rec, bad = tok.decode(ids)
        t2 = time.perf_counter()
        enc_s, dec_s = min(enc_s, t1 - t0), min(dec_s, t2 - t1)
    n = len(test)
    return {
        "scale": scale,
        "vocab_size": tok.vocab_size,
        "tokens_per_chunk": float(np.mean([len(s) for s in ids])),
        "l1": float(np.abs(rec - test).mean()),
        "malformed": int(bad.sum()),
        "encode_per_s": n / enc_s,
        "decode_per_s": n / dec_s,
        "chunks_per_s": n / (enc_s + dec_s),
        "fit_s": fit_s,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="last line: one JSON object")
    ap.add_argument("--fit", type=int, default=4000, help="chunks to fit on")
    ap.add_argument("--test", type=int, default=4000, help="held-out chunks to measure on")
    ap.add_argument("--vocab", type=int, default=1024)
    ap.add_argument("--dataset", help="measure on this dataset's normalized chunks (first 80%% of episodes fit, rest "
                                      "test)")
    args = ap.parse_args()

    if args.dataset:
        from omega0.data import DatasetMeta
        from omega0.tokenizer.dataset import dataset_chunks

        n_ep = DatasetMeta.load(args.dataset).num_episodes
        split = max(1, int(n_ep * 0.8))
        if split >= n_ep:
            raise SystemExit(f"{args.dataset}: needs at least 2 episodes for a held-out split, has {n_ep}")
        fit, stats = dataset_chunks(args.dataset, HORIZON, max_chunks=args.fit, episodes=list(range(split)))
        test, _ = dataset_chunks(args.dataset, HORIZON, stats, max_chunks=args.test, episodes=list(range(split, n_ep)))
        source = f"{len(test)} held-out chunks of {args.dataset}"
    else:
        fit = smooth_chunks(args.fit, HORIZON, rng=np.random.default_rng(0))
        test = smooth_chunks(args.test, HORIZON, rng=np.random.default_rng(1))
        source = f"{args.test} held-out smooth synthetic chunks"
    raw = HORIZON * fit.shape[-1]
    naive = naive_bins(fit, test)
    rows = [fast_row(fit, test, s, args.vocab) for s in SCALES]

    print(f"whole-body FAST on {source} ({HORIZON} x {fit.shape[-1]}), one core")
    print(f"{'method':<20}{'vocab':>7}{'tokens/chunk':>14}{'vs raw':>8}{'L1':>10}{'enc/s':>9}{'dec/s':>9}"
          f"{'enc+dec/s':>11}")
    print(f"{'raw DCT integers':<20}{'-':>7}{raw:>14.1f}{1.0:>7.1f}x{'-':>10}{'-':>9}{'-':>9}{'-':>11}")
    print(f"{'naive 256-bin':<20}{256:>7}{naive['tokens_per_chunk']:>14.1f}{raw / naive['tokens_per_chunk']:>7.1f}x"
          f"{naive['l1']:>10.4f}{'-':>9}{'-':>9}{naive['chunks_per_s']:>11.0f}")
    for r in rows:
        print(f"{'FAST scale ' + format(r['scale'], 'g'):<20}{r['vocab_size']:>7}{r['tokens_per_chunk']:>14.1f}"
              f"{raw / r['tokens_per_chunk']:>7.1f}x{r['l1']:>10.4f}{r['encode_per_s']:>9.0f}{r['decode_per_s']:>9.0f}"
              f"{r['chunks_per_s']:>11.0f}")
    d = next(r for r in rows if r["scale"] == DEFAULT_SCALE)
    print(f"goals at scale {DEFAULT_SCALE:g}: L1 {d['l1']:.4f} <= 0.02 {'met' if d['l1'] <= 0.02 else 'NOT met'}; "
          f"{d['chunks_per_s']:.0f} chunks/s >= 2000 {'met' if d['chunks_per_s'] >= 2000 else 'NOT met'}")
    if args.json:
        print(json.dumps({
            "tokens_per_chunk": d["tokens_per_chunk"], "l1": d["l1"], "chunks_per_s": d["chunks_per_s"],
            "encode_per_s": d["encode_per_s"], "decode_per_s": d["decode_per_s"], "scale": DEFAULT_SCALE,
            "raw_tokens_per_chunk": raw, "naive_256_bin": naive, "scales": rows,
        }))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
