"""`omega0 serve`: serve a trained checkpoint over WebSocket."""

from __future__ import annotations

import logging
import os
import sys


def register(subparsers, name: str, help_text: str) -> None:
    p = subparsers.add_parser(
        name,
        help=help_text,
        description="Serve an Omega0Policy checkpoint directory (model.safetensors, config.json, "
        "norm_stats.json) over WebSocket with msgpack messages. Health check: GET /healthz.",
    )
    p.add_argument("--checkpoint", required=True, metavar="DIR", help="checkpoint directory")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1; 0.0.0.0 exposes it)")
    p.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 picks a free one)")
    p.add_argument("--api-key", default=os.environ.get("OMEGA0_API_KEY"),
                   help="require 'Authorization: Bearer KEY' (default: $OMEGA0_API_KEY, else none)")
    p.add_argument("--max-message-mb", type=float, default=16.0, help="largest accepted message (MiB)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads for inference")
    p.set_defaults(func=_serve)


def _serve(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from omega0.runtime.server import PolicyServer, ServerConfig

    try:
        from omega0.models import CheckpointError, Omega0Policy
    except ImportError as exc:
        print(f"omega0 serve: the policy package is unavailable: {exc}", file=sys.stderr)
        return 2
    if not os.path.isdir(args.checkpoint):
        print(f"omega0 serve: checkpoint directory {args.checkpoint!r} does not exist", file=sys.stderr)
        return 2
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    try:
        policy = Omega0Policy.from_pretrained(args.checkpoint)
        if hasattr(policy, "eval"):
            policy.eval()
        config = ServerConfig(host=args.host, port=args.port, api_key=args.api_key or None,
                              max_message_bytes=int(args.max_message_mb * 2**20))
    except (CheckpointError, FileNotFoundError, ValueError, KeyError) as exc:
        print(f"omega0 serve: cannot load {args.checkpoint}: {exc}", file=sys.stderr)
        return 2
    server = PolicyServer(policy, config)
    print(f"serving {args.checkpoint} on ws://{args.host}:{args.port} (Ctrl-C stops)", flush=True)
    server.serve_forever()
    return 0
