"""`omega0 deploy sonic` (stream a checkpoint's latents to SONIC over ZMQ) and `omega0 deploy stamp`
(record which controller's latent space a checkpoint predicts)."""

from __future__ import annotations

import logging
import sys

from omega0.cli_support import UsageError, add_group

logger = logging.getLogger(__name__)


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser(
        "sonic", help="stream a checkpoint's latents to SONIC's deploy (ZMQ protocol v4)",
        description="Run the receding-horizon executor with a checkpoint and stream its latents to SONIC's "
        "released deploy (gear_sonic_deploy, --input-type zmq_manager) as protocol-v4 tokens at 50 Hz, reading "
        "the robot state from SONIC's g1_debug topic. A stall or crash of the policy, a lost robot state, the "
        "end of the run and Ctrl-C send SONIC's stop command (its damping-only command). See docs/deployment.md.")
    p.add_argument("--checkpoint", required=True, metavar="DIR",
                   help="policy checkpoint (or run directory); its latent space must be the SONIC decoder's")
    p.add_argument("--zmq", required=True, metavar="HOST[:PORT]",
                   help="where to bind our publisher, which SONIC connects to (its --zmq-host/--zmq-port; "
                   "default port 5556)")
    p.add_argument("--robot", required=True, metavar="HOST[:PORT]",
                   help="SONIC's state publisher, topic g1_debug (default port 5557)")
    dec = p.add_mutually_exclusive_group(required=True)
    dec.add_argument("--sonic-decoder", metavar="ONNX", help="the model_decoder.onnx SONIC runs (hashed)")
    dec.add_argument("--sonic-decoder-hash", metavar="HEX",
                     help="its fingerprint (first 16 hex digits of its sha256), if the file is not on this host")
    p.add_argument("--task", required=True, help="the task instruction")
    p.add_argument("--camera", required=True, choices=("blank",),
                   help="image source; 'blank' (black frames) is for bench tests with the robot hoisted only")
    p.add_argument("--policy-url", default=None, metavar="WS_URL",
                   help="use a policy server (omega0 serve policy) instead of loading the checkpoint here")
    p.add_argument("--api-key-file", default=None, metavar="FILE", help="the policy server's key")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many 30 Hz steps")
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="no new latent this long: SONIC stop (default 1.0; SONIC itself warns after 0.2)")
    p.add_argument("--no-start", action="store_true",
                   help="do not send SONIC's start command (start its control loop yourself)")
    p.add_argument("--execute", type=int, default=None, help="executor's K (default the executor's)")
    p.set_defaults(func=_sonic)

    s = sub.add_parser(
        "stamp", help="record the latent space a checkpoint predicts",
        description="Write latent_space.json into a checkpoint: the simulator codec's latent space, or a SONIC "
        "decoder's. Do this only for a checkpoint trained on latents of that controller.")
    s.add_argument("--checkpoint", required=True, metavar="DIR")
    g = s.add_mutually_exclusive_group(required=True)
    g.add_argument("--sim", action="store_true", help="the simulator codec's latent space")
    g.add_argument("--sonic-decoder", metavar="ONNX", help="that SONIC decoder's latent space")
    g.add_argument("--sonic-decoder-hash", metavar="HEX")
    s.add_argument("--controller-dir", default=None, help="with --sim: the codec (default the shipped one)")
    s.add_argument("--force", action="store_true", help="replace a different record")
    s.set_defaults(func=_stamp)


def _sonic_space(args) -> dict:
    from omega0.training import checkpoint as ck  # lazy: a command loads what it runs

    if args.sonic_decoder:
        return ck.latent_space(ck.SONIC, ck.sonic_decoder_fingerprint(args.sonic_decoder))
    return ck.latent_space(ck.SONIC, args.sonic_decoder_hash)


def _stamp(args) -> int:
    from omega0.training import checkpoint as ck  # lazy: a command loads what it runs

    ckpt = ck.resolve_checkpoint(args.checkpoint)
    space = (ck.latent_space(ck.SIM_CODEC, ck.sim_codec_fingerprint(args.controller_dir)) if args.sim
             else _sonic_space(args))
    if (ckpt / ck.LATENT_SPACE_FILE).is_file():
        have = ck.read_latent_space(ckpt)
        if have != space and not args.force:
            raise UsageError(f"{ckpt} already records {ck.describe_latent_space(have)}; --force replaces it")
    path = ck.write_latent_space(ckpt, space)
    print(f"{path}: {ck.describe_latent_space(space)}")
    return 0


def _sonic(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from omega0.runtime.sonic_zmq import POSE_PORT, STATE_PORT, parse_endpoint  # lazy: a command loads what it runs
    from omega0.training import checkpoint as ck  # lazy: a command loads what it runs

    bind = parse_endpoint(args.zmq, POSE_PORT)
    robot = parse_endpoint(args.robot, STATE_PORT)
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    ckpt = ck.resolve_checkpoint(args.checkpoint)
    ck.check_latent_space(ckpt, _sonic_space(args), "deploy sonic")  # before anything moves

    import numpy as np  # lazy: a command loads what it runs

    from omega0.data.keys import IMAGE_EGO  # lazy: a command loads what it runs
    from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor  # lazy: a command loads what it runs
    from omega0.runtime.sonic_deploy import DeployConfig, SonicDeployment  # lazy: a command loads what it runs
    from omega0.runtime.sonic_zmq import SonicZmqLink  # lazy: a command loads what it runs

    if args.policy_url:
        from omega0.runtime.cli import api_key  # lazy: a command loads what it runs
        from omega0.runtime.client import PolicyClient, RemotePolicy  # lazy: a command loads what it runs

        args.api_key = None
        policy = RemotePolicy(PolicyClient(args.policy_url, api_key=api_key(args)))
        from omega0.data.normalize import NormStats  # lazy: a command loads what it runs

        local = NormStats.load(ckpt / "norm_stats.json") if (ckpt / "norm_stats.json").is_file() else None
        if local is not None and local.fingerprint() != policy.norm_stats.fingerprint():
            raise UsageError(f"the policy at {args.policy_url} is not {ckpt} (their norm stats differ)")
    else:
        from omega0.models import Omega0Policy  # lazy: a command loads what it runs

        policy = Omega0Policy.from_pretrained(ckpt)
        policy.eval()
    keys = list(getattr(policy, "image_keys", None) or [IMAGE_EGO])
    logger.warning("--camera blank: the policy sees black frames; for bench tests with the robot hoisted only")

    def observe(state):
        return {k: np.zeros((96, 96, 3), np.uint8) for k in keys}

    ex_cfg = ExecutorConfig() if args.execute is None else ExecutorConfig(execute=args.execute)
    executor = RecedingHorizonExecutor(policy, ex_cfg)
    link = SonicZmqLink(bind, robot)
    try:
        dep = SonicDeployment(executor, link, observe,
                              DeployConfig(timeout_s=args.timeout, send_start=not args.no_start))
        print(f"streaming to SONIC from tcp://{bind[0]}:{link.port}, robot state from tcp://{robot[0]}:{robot[1]} "
              "(Ctrl-C stops: SONIC's stop command)", flush=True)
        stats = dep.run(args.task, max_steps=args.max_steps)
    finally:
        link.close()
    print(f"{stats.steps} policy steps, {stats.tokens} tokens, {stats.refused} refused; stopped: {stats.stopped}",
          file=sys.stderr if stats.stopped != "deployment ended" else sys.stdout)
    return 0 if stats.stopped == "deployment ended" else 1
