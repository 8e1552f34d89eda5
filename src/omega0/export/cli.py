"""`omega0 export onnx`: the policy update of a checkpoint as an ONNX graph (omega0.export.onnx)."""

from __future__ import annotations

import argparse

from omega0.cli_support import add_group


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", ",").split(",")
    try:
        vals = tuple(int(p) for p in parts if p.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N or HxW, got {text!r}") from None
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected N or HxW with positive sides, got {text!r}")
    return vals


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser(
        "onnx", help="write the policy update (image encoder, predictor, fusion, DDIM loop) as ONNX",
        description="Export one policy update of a checkpoint (batch 1: the view's image encoder, the predictor, "
                    "the condition fusion and every DDIM step of the DiT, unrolled) to OUT/policy_update.onnx, "
                    "with the checkpoint's files beside it. Run it with `omega0 serve policy --checkpoint OUT "
                    "--backend onnx` (the instruction's text features still come from the PyTorch text encoder, "
                    "once per instruction).")
    p.add_argument("--checkpoint", required=True, metavar="DIR", help="policy checkpoint directory")
    p.add_argument("--out", required=True, metavar="DIR", help="export directory (created)")
    p.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the checkpoint's sample_steps)")
    p.add_argument("--image-size", type=_size, default=None, metavar="HxW",
                   help="the camera image size the graph takes (default: the image encoder's crop)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT")
    p.add_argument("--no-check", action="store_true", help="skip the parity check against PyTorch")
    p.set_defaults(func=_onnx)


def _onnx(args: argparse.Namespace) -> int:
    from omega0.export.onnx import check_parity, export_onnx  # lazy: a command loads what it runs

    out = export_onnx(args.checkpoint, args.out, steps=args.steps, image_size=args.image_size,
                      overwrite=args.overwrite)
    print(f"wrote {out}/policy_update.onnx")
    if not args.no_check:
        diff = check_parity(out)
        print(f"parity with PyTorch (random image and state, 3-frame RTC prefix): max |diff| = {diff:.2e} "
              f"(normalized action units)")
        if diff > 1e-4:
            print("omega0 export onnx: parity check FAILED (> 1e-4)")
            return 1
    return 0
