"""`omega0 cache`: precompute and list frozen-encoder feature caches of a dataset."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from omega0.cli_support import UsageError, add_group, bounded, error_line


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser("build", help="compute one encoder's features for every frame (or instruction)",
                       description="Precompute frozen features into DATASET/cache/<encoder>-<hash>/ "
                       "(safetensors shards; the hash covers the encoder's config and weights).")
    p.add_argument("--dataset", required=True, metavar="DIR")
    p.add_argument("--encoder", required=True, choices=("vjepa", "t5", "wan", "vlm", "all"),
                   help="vjepa: current-image tokens; t5: instruction features; wan: future-window latents; "
                   "vlm: action-VLM prefix; all: every encoder the policy uses")
    p.add_argument("--config", default="tiny", help="training preset whose policy's encoders to use (default tiny)")
    p.add_argument("--checkpoint", metavar="DIR", help="take the encoders from this policy checkpoint instead")
    p.add_argument("--views", help="comma-separated view keys (default: every view of the dataset)")
    p.add_argument("--batch-size", type=bounded(int, 1, 65536), default=16, help="frames encoded at once (default 16)")
    p.add_argument("--wan-mode", choices=("stream", "reference"), default="stream",
                   help="wan only. stream (default, what training reads): encode each episode once and take "
                   "every row's targets from that pass; reference: encode each row's own window (~7x slower)")
    p.add_argument("--overwrite", action="store_true", help="rebuild even if the cache exists")
    p.add_argument("--device", choices=("cpu", "cuda"), default=None)
    p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                   help="training-config overrides (model.FIELD=..., vlm_checkpoint=DIR, init_seed=N)")
    p.set_defaults(func=_build)
    q = sub.add_parser("ls", help="list a dataset's caches")
    q.add_argument("--dataset", required=True, metavar="DIR")
    q.set_defaults(func=_ls)


def _build(args) -> int:
    # lazy: a command loads what it runs
    import torch

    from omega0.data import DatasetMeta, NormStats
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec
    from omega0.training.config import resolve_config
    from omega0.training.recipes import build_policy

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    overrides = list(args.overrides)
    if args.checkpoint:
        overrides.append(f"init_from={args.checkpoint}")
    try:
        cfg = resolve_config(args.config, "stage2", overrides)
        meta = DatasetMeta.load(args.dataset)
    except (KeyError, ValueError) as exc:
        print(f"omega0 cache build: {error_line(exc)}", file=sys.stderr)
        return 2
    policy = build_policy(cfg, NormStats.from_dataset(args.dataset))
    dev = args.device or ("cuda" if torch.cuda.is_available() else "cpu")
    policy.to(dev).eval()
    views = tuple(v.strip() for v in args.views.split(",")) if args.views else tuple(meta.views)
    fps = policy.encoder_fingerprints()
    encoders = [e for e in ENCODERS if FINGERPRINT_NAME[e] in fps] if args.encoder == "all" else [args.encoder]
    try:
        for enc in encoders:
            spec = policy_cache_spec(policy, enc, views, wan_mode=args.wan_mode)
            path = build_cache(args.dataset, spec, batch_size=args.batch_size, overwrite=args.overwrite)
            print(path)
    except ValueError as exc:
        print(f"omega0 cache build: {error_line(exc)}", file=sys.stderr)
        return 2
    return 0


def _ls(args) -> int:
    if not Path(args.dataset).is_dir():
        raise UsageError(f"dataset directory {args.dataset} does not exist")
    root = Path(args.dataset) / "cache"
    if not root.is_dir():
        print(f"{args.dataset}: no caches")
        return 0
    for d in sorted(root.iterdir()):
        idx = d / "index.json"
        if d.name.startswith(".tmp-"):
            print(f"{d.name}\t(incomplete: an interrupted build)")
        elif idx.is_file():
            info = json.loads(idx.read_text())
            rows = info["shards"][-1]["stop"] if info["shards"] else 0
            print(f"{d.name}\t{info['encoder']}\trows={rows}\tviews={','.join(info.get('views', []))}\t"
                  f"frames={info['num_frames']}")
    return 0
