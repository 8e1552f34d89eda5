"""`omega0 tokenizer fit|eval`: fit the whole-body FAST tokenizer on a dataset and report L_tok."""

from __future__ import annotations

import json
import logging

from omega0.cli_support import add_group

logger = logging.getLogger(__name__)


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)

    p = sub.add_parser("fit", help="fit a FAST tokenizer on a dataset's normalized action chunks")
    p.add_argument("--dataset", action="append", required=True, metavar="DIR",
                   help="an ω-HOME / LeRobot v3.0 dataset (repeat to mix several: merged stats)")
    p.add_argument("--out", required=True, help="output directory (config.json, tokenizer.json, norm_stats.json)")
    p.add_argument("--scale", type=float, default=10.0, help="DCT coefficient scale before rounding (default 10)")
    p.add_argument("--vocab", type=int, default=1024, help="BPE vocabulary size (default 1024)")
    p.add_argument("--horizon", type=int, default=25, help="chunk length H (default 25)")
    p.add_argument("--stride", type=int, default=1, help="frames between chunk starts (default 1)")
    p.add_argument("--max-chunks", type=int, default=50_000, help="seeded random subset size (default 50000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_fit)

    p = sub.add_parser("eval", help="tokens per chunk, L1 (L_tok) and chunks/s of a tokenizer on a dataset")
    p.add_argument("--tokenizer", required=True, metavar="DIR", help="a directory written by `omega0 tokenizer fit`")
    p.add_argument("--dataset", required=True, metavar="DIR", help="an ω-HOME dataset")
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--max-chunks", type=int, default=20_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_eval)


def _fit(args) -> int:
    # lazy: a command loads what it runs
    from omega0.tokenizer.dataset import dataset_chunks, evaluate, fit_from_dataset, save_with_stats

    tok, stats = fit_from_dataset(
        args.dataset, horizon=args.horizon, scale=args.scale, vocab_size=args.vocab,
        stride=args.stride, max_chunks=args.max_chunks, seed=args.seed,
    )
    out = save_with_stats(tok, args.out, stats)
    print(f"wrote {out}: {tok!r}")
    for root in args.dataset:
        chunks, _ = dataset_chunks(root, args.horizon, stats, args.stride, min(args.max_chunks, 5000), seed=args.seed)
        r = evaluate(tok, chunks)
        print(f"{root}: {r['tokens_per_chunk']:.1f} tokens/chunk (raw {r['raw_values_per_chunk']}), L1 {r['l1']:.4f}")
    return 0


def _eval(args) -> int:
    from omega0.tokenizer.dataset import dataset_chunks, evaluate, load_stats  # lazy: a command loads what it runs
    from omega0.tokenizer.fast import FastTokenizer  # lazy: a command loads what it runs

    tok = FastTokenizer.load(args.tokenizer)
    stats = load_stats(args.tokenizer, tok)
    if stats is None:
        logger.warning("%s has no norm_stats.json: normalizing with the evaluated dataset's own stats", args.tokenizer)
    chunks, stats = dataset_chunks(args.dataset, tok.config.horizon, stats, args.stride, args.max_chunks,
                                   seed=args.seed)
    r = evaluate(tok, chunks)
    r.update(scale=tok.config.scale, vocab_size=tok.vocab_size, horizon=tok.config.horizon)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{'chunks':<22}{r['num_chunks']}")
        print(f"{'tokens per chunk':<22}{r['tokens_per_chunk']:.1f} (max {r['max_tokens_per_chunk']}, raw "
              f"{r['raw_values_per_chunk']})")
        print(f"{'L1 (L_tok)':<22}{r['l1']:.5f}")
        print(f"{'malformed':<22}{r['malformed']}")
        print(f"{'chunks/s (enc+dec)':<22}{r['chunks_per_s']:.0f}")
    return 0
