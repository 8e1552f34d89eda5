"""`omega0 serve policy`: serve a trained checkpoint over WebSocket."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from omega0.cli_support import UsageError, add_group, bounded

logger = logging.getLogger(__name__)


KEY_ENV = "OMEGA0_API_KEY"


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser(
        "policy",
        help="serve a policy checkpoint directory",
        description="Serve an Omega0Policy checkpoint directory (model.safetensors, config.json, "
        "norm_stats.json) over WebSocket with msgpack messages. Health check: GET /healthz.",
    )
    p.add_argument("--checkpoint", required=True, metavar="DIR", help="checkpoint directory")
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1; 0.0.0.0 exposes it)")
    p.add_argument("--port", type=bounded(int, 0, 65535), default=8765,
                   help="TCP port (default 8765; 0 picks a free one)")
    key = p.add_mutually_exclusive_group()
    key.add_argument("--api-key-file", metavar="FILE",
                     help="require 'Authorization: Bearer KEY' with KEY the first line of FILE (keep it 0600)")
    key.add_argument("--api-key", default=None,
                     help=f"the key itself (visible to every user in `ps`: prefer ${KEY_ENV} or --api-key-file); "
                     f"default ${KEY_ENV}, else none")
    p.add_argument("--insecure", action="store_true",
                   help="allow serving beyond loopback (e.g. --host 0.0.0.0) without an API key")
    p.add_argument("--idle-timeout", type=bounded(float, 0), default=300.0, metavar="S",
                   help="close a connection silent this many seconds (default 300; 0: never)")
    p.add_argument("--max-message-mb", type=bounded(float, 0.001, 1024), default=16.0,
                   help="largest accepted message (MiB)")
    p.add_argument("--max-steps", type=bounded(int, 1, 10_000), default=100, metavar="N",
                   help="largest denoising `steps` one request may ask for (default 100)")
    p.add_argument("--max-batch", type=bounded(int, 1, 1024), default=8, metavar="N",
                   help="largest batch of observations in one 'infer' (default 8)")
    p.add_argument("--max-request-steps", type=bounded(int, 1, 10**7), default=256, metavar="N",
                   help="largest steps x batch of one 'infer' request: bounds how long one client holds the "
                   "single inference worker while others wait (default 256)")
    p.add_argument("--threads", type=bounded(int, 1, 1024), default=None, help="torch CPU threads for inference")
    p.add_argument("--backend", choices=("torch", "onnx"), default="torch",
                   help="run the update in PyTorch, or the ONNX graph `omega0 export onnx` wrote into the checkpoint")
    p.set_defaults(func=_serve)


def api_key(args) -> str | None:
    """The key from --api-key-file, --api-key or $OMEGA0_API_KEY (in that order), or None."""
    if args.api_key_file:
        path = Path(args.api_key_file)
        try:
            text = path.read_text()
        except OSError as exc:
            raise UsageError(f"cannot read the API key file {path}: {exc.strerror or exc}") from None
        key = text.splitlines()[0].strip() if text.strip() else ""
        if not key:
            raise UsageError(f"the API key file {path} is empty")
        if os.name == "posix" and path.stat().st_mode & 0o077:
            logger.warning("API key file %s is readable by other users (chmod 600 %s)", path, path)
        return key
    if args.api_key is not None:
        if not args.api_key.strip():
            raise UsageError("--api-key is empty")
        logger.warning("--api-key on the command line is visible to every user of this machine (ps); "
                       "pass it in $%s or --api-key-file", KEY_ENV)
        return args.api_key.strip()
    return os.environ.get(KEY_ENV, "").strip() or None


def check_exposure(host: str, key: str | None, insecure: bool) -> None:
    """Refuse to serve beyond loopback without a key unless --insecure says it is meant."""
    from omega0.runtime.server import _is_loopback  # lazy: a command loads what it runs

    if key is None and not _is_loopback(host):
        if not insecure:
            raise UsageError(f"--host {host} serves beyond this machine and no API key is set: anyone who can reach "
                             f"the port could drive the robot; set ${KEY_ENV} or --api-key-file FILE, or pass "
                             f"--insecure if that is really meant")
        logger.warning("serving on %s WITHOUT an API key (--insecure)", host)


def _serve(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from omega0.runtime.server import PolicyServer, ServerConfig  # lazy: a command loads what it runs

    try:
        key = api_key(args)
        check_exposure(args.host, key, args.insecure)
    except UsageError as exc:
        print(f"omega0 serve policy: {exc}", file=sys.stderr)
        return 2

    try:
        from omega0.models import CheckpointError, Omega0Policy  # lazy: a command loads what it runs
    except ImportError as exc:
        print(f"omega0 serve policy: the policy package is unavailable: {exc}", file=sys.stderr)
        return 2
    if not os.path.isdir(args.checkpoint):
        print(f"omega0 serve policy: checkpoint directory {args.checkpoint!r} does not exist", file=sys.stderr)
        return 2
    if args.threads:
        import torch  # lazy: a command loads what it runs

        torch.set_num_threads(args.threads)
    try:
        config = ServerConfig(host=args.host, port=args.port, api_key=key,
                              max_message_bytes=int(args.max_message_mb * 2**20), max_steps=args.max_steps,
                              max_batch=args.max_batch, max_request_steps=args.max_request_steps,
                              idle_timeout_s=args.idle_timeout if args.idle_timeout > 0 else None)
    except ValueError as exc:  # the server's settings, before the checkpoint is blamed for anything
        print(f"omega0 serve policy: {exc}", file=sys.stderr)
        return 2
    try:
        if getattr(args, "backend", "torch") == "onnx":
            from omega0.export.onnx import OnnxPolicy  # lazy: a command loads what it runs

            policy = OnnxPolicy(args.checkpoint, threads=args.threads)
        else:
            policy = Omega0Policy.from_pretrained(args.checkpoint)
        if hasattr(policy, "eval"):
            policy.eval()
    except (CheckpointError, FileNotFoundError, ValueError, KeyError) as exc:
        print(f"omega0 serve policy: cannot load {args.checkpoint}: {exc}", file=sys.stderr)
        return 2
    server = PolicyServer(policy, config)
    print(f"serving {args.checkpoint} on ws://{args.host}:{args.port} (Ctrl-C stops)", flush=True)
    server.serve_forever()
    return 0
