"""`omega0 train {stage1,stage2,stage3}`: run a training stage (one process, or under torchrun);
`omega0 train vision`: self-supervised pretraining of the sim preset's image encoder."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from omega0.cli_support import add_group, error_line

STAGE_HELP = {
    "stage1": "Stage 1: the whole-body action VLM on FAST action tokens",
    "stage2": "Stage 2: predictor, state encoder, fusion and action DiT (frozen encoders, cached features)",
    "stage3": "Stage 3: fine-tune from a Stage-2 checkpoint on robot data with training-time RTC",
}

EPILOG = """overrides: any training-config field as KEY=VALUE, e.g. lr=3e-4 batch_size=64
views=observation.images.ego,observation.images.exo; model.FIELD=VALUE sets a field of the model's
config (model.use_state=false, model.dit.depth=6; in stage1, of the action VLM's: model.image_size=96).
`--set KEY=VALUE` is the same as a positional KEY=VALUE (one parser; a later key wins). Each value is
typed against its field (true/false, none, comma-separated tuples); a bad key or value is refused
with the key and the type it expects. --print-config shows them all.
Distributed: torchrun --nproc_per_node=8 -m omega0.cli train stage2 --config full --dataset DIR"""


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    for stage, text in STAGE_HELP.items():
        p = sub.add_parser(stage, help=text, description=text, epilog=EPILOG,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("--config", default="tiny", help="training preset: tiny | sim | full (default tiny)")
        p.add_argument("--dataset", action="append", default=[], metavar="DIR",
                       help="an ω-HOME dataset (repeat to mix several; weights: dataset_weights=a,b)")
        p.add_argument("--out", help="run directory (default outputs/train/<stage>-<config>)")
        p.add_argument("--resume", metavar="DIR", help="resume from a run directory (its newest checkpoint) or a "
                                                       "checkpoint")
        p.add_argument("--steps", type=int, help="total steps (overrides the preset)")
        p.add_argument("--init-from", metavar="DIR", help="stage3: the Stage-2 checkpoint to start from")
        if stage != "stage1":
            p.add_argument("--policy", choices=("omega0", "act", "dp"), default=None,
                           help="what to train: the ω-0 policy (default) or the ACT / Diffusion Policy "
                                "baseline, from scratch on the same data with the same recipe")
        p.add_argument("--device", choices=("cpu", "cuda"), help="default: cuda when available")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="a config override, the same as a positional KEY=VALUE (repeatable)")
        p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
        p.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                       help="config overrides (model.FIELD=VALUE for the model's config); the same as --set KEY=VALUE")
        p.set_defaults(func=_train, stage=stage)
    v = sub.add_parser("vision", help="pretrain the sim preset's V-JEPA encoder on a dataset's images (masked patches)",
                       description="Self-supervised pretraining (masked-patch pixel prediction) of the sim "
                       "preset's random-init V-JEPA 2 encoder on a dataset's own images; use the result with "
                       "vision_init=DIR in `omega0 train stage2/stage3` and `omega0 cache build`.")
    v.add_argument("--dataset", action="append", default=[], metavar="DIR", help="an ω-HOME dataset (repeatable)")
    v.add_argument("--labels", action="append", default=[], metavar="NPZ",
                   help="frames labelled with object positions (`omega0 sim object-labels`, repeatable): adds the "
                        "localization loss")
    v.add_argument("--label-weight", type=float, default=1.0, help="weight of the localization loss")
    v.add_argument("--out", required=True, help="output directory (a VJEPA2Model save_pretrained dir); replaced")
    v.add_argument("--model", default="sim", help="model preset whose encoder is pretrained (default sim)")
    v.add_argument("--views", default=None, help="comma-separated view keys (default: the ego camera)")
    v.add_argument("--steps", type=int, default=3000)
    v.add_argument("--batch-size", type=int, default=64)
    v.add_argument("--lr", type=float, default=1e-3)
    v.add_argument("--frame-stride", type=int, default=2, help="use every n-th frame")
    v.add_argument("--seed", type=int, default=0)
    v.set_defaults(func=_vision)


def _vision(args) -> int:
    from omega0.training.vision import VisionSSLConfig, pretrain_vision  # lazy: a command loads what it runs

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    kw = {"views": tuple(v for v in args.views.split(",") if v)} if args.views else {}
    try:
        cfg = VisionSSLConfig(model=args.model, steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                              frame_stride=args.frame_stride, seed=args.seed, label_weight=args.label_weight, **kw)
        out = pretrain_vision(args.dataset, args.out, cfg, labels=args.labels)
    except (ValueError, OSError, KeyError) as exc:
        print(f"omega0 train vision: {error_line(exc)}", file=sys.stderr)
        return 2
    print(json.dumps(json.loads((Path(out) / "vision_ssl.json").read_text())))
    return 0


def _train(args) -> int:
    from omega0.training.config import resolve_config  # lazy: a command loads what it runs

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = resolve_config(args.config, args.stage, _overrides(args))
    except (KeyError, ValueError) as exc:
        print(f"omega0 train {args.stage}: {error_line(exc)}", file=sys.stderr)
        return 2
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2))
        return 0
    if args.resume:  # before any data is read: a run without a complete checkpoint is one line
        from omega0.training.checkpoint import CheckpointError, latest_checkpoint  # lazy: a command loads what it runs

        try:
            latest_checkpoint(args.resume)
        except CheckpointError as exc:
            print(f"omega0 train {args.stage}: --resume: {error_line(exc)}", file=sys.stderr)
            return 2
    return _fit(args, cfg, _out_dir(args, cfg))


def _overrides(args) -> list[str]:
    """KEY=VALUE overrides (positional, then --set: the same strings for the same parser,
    omega0.overrides.parse_overrides, in resolve_config), then those the options stand for."""
    overrides = list(args.overrides) + list(args.set)
    if args.dataset:
        overrides.append("datasets=" + ",".join(args.dataset))
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    if args.init_from:
        overrides.append(f"init_from={args.init_from}")
    if getattr(args, "policy", None):
        overrides.append(f"policy={args.policy}")
    return overrides


def _out_dir(args, cfg) -> Path:
    """--out; else the run directory being resumed; else outputs/train/<stage>-<config>[-<policy>]."""
    if args.out:
        return Path(args.out)
    if args.resume:  # continue in the run directory being resumed
        r = Path(args.resume)
        return r.parent if (r / "trainer_state.json").is_file() else r
    suffix = "" if cfg.policy == "omega0" else f"-{cfg.policy}"
    return Path("outputs/train") / (f"{args.stage}-{cfg.name}" + suffix)


def _fit(args, cfg, out: Path) -> int:
    """Build the recipe and train (on every rank of a torchrun); the main rank prints a JSON summary."""
    # lazy: a command loads what it runs
    from omega0.training import checkpoint as ckpt_io
    from omega0.training.cache import CacheError
    from omega0.training.distributed import cleanup_distributed, init_distributed
    from omega0.training.recipes import make_recipe
    from omega0.training.trainer import Trainer

    env = init_distributed(args.device)
    try:
        try:
            recipe = make_recipe(cfg)
        except (CacheError, ValueError, OSError, KeyError) as exc:  # bad data, cache or config
            print(f"omega0 train {args.stage}: {error_line(exc)}", file=sys.stderr)
            return 2
        trainer = Trainer(cfg, recipe, out, env)
        try:
            res = trainer.fit(resume=args.resume)
        except ckpt_io.CheckpointError as exc:  # e.g. resuming with another batch size or dataset
            print(f"omega0 train {args.stage}: {error_line(exc)}", file=sys.stderr)
            return 2
        if env.is_main:
            summary = {"step": res.step, "checkpoint": str(res.checkpoint) if res.checkpoint else None,
                       "final_loss": res.losses[-1] if res.losses else None,
                       "val": res.val_history[-1] if res.val_history else None, "interrupted": res.interrupted}
            print(json.dumps(summary))
        del trainer, recipe
        return 0
    finally:
        cleanup_distributed()
