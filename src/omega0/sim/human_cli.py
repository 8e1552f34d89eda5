"""`omega0 human ...`: human motion for Stage 2 (read, retarget to the G1, replay, filter, record)."""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

from omega0.cli_support import UsageError, add_group

os.environ.setdefault("MUJOCO_GL", "egl")  # before any mujoco import


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)

    def sources(p: argparse.ArgumentParser) -> None:
        p.add_argument("--source", required=True,
                       help="'holosoma' (the demo motions in the holosoma-retargeting 0.1.0 wheel), or a "
                            "joint-position "
                            ".npz file or a folder of them (joint_positions (T,J,3), joint_names, fps[, up, height])")
        p.add_argument("--wheel", type=Path, default=None,
                       help="the holosoma wheel (default: $OMEGA0_HOLOSOMA_WHEEL or ~/.cache/omega0/; `make "
                            "human-data`)")
        p.add_argument("--sequences", type=int, default=None, help="only the first N sequences")
        p.add_argument("--max-seconds", type=float, default=None, help="cut each sequence to its first S seconds")
        p.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")

    p = sub.add_parser(
        "replay", help="retarget human motion to the G1, replay it through the latent controller, filter, record",
        description="Canonicalize (z-up, zero-yaw, ground at 0, G1 size, 30 Hz), retarget with mink IK, split into "
        "windows, replay each window encoder -> latent (by default the decoder inverted from it) -> decoder -> "
        "World in an empty room, discard windows the controller cannot track, and write the kept ones as an "
        "ω-HOME dataset (Stage 2's human-replay data).")
    sources(p)
    p.add_argument("--out", type=Path, required=True, help="dataset directory (created; must not exist)")
    p.add_argument("--window-s", type=float, default=4.0, help="window length in seconds")
    p.add_argument("--max-keypoint-error", type=float, default=0.08,
                   help="m: mean retargeting keypoint error of a window")
    p.add_argument("--max-error", "--max-joint-error", dest="max_joint_error", type=float, default=0.15,
                   help="rad: joint RMS tracking error of a window")
    p.add_argument("--max-base-drift", type=float, default=0.25, help="m: planar base drift from the reference path")
    p.add_argument("--max-height-error", type=float, default=0.08, help="m: pelvis height error")
    p.add_argument("--controller", type=Path, default=None, help="motion codec checkpoint dir (default: shipped)")
    p.add_argument("--latent", choices=("invert", "encode"), default="invert",
                   help="each step's latent: the decoder inverted from the encoder's latent (default; the codec "
                   "was not trained on human motion) or the encoder's own (SONIC's path)")
    p.set_defaults(func=_replay)

    p = sub.add_parser("retarget", help="retarget human motion to the G1 and report the keypoint error",
                       description="Canonicalize and retarget; write the G1 motions (joints, base, keypoints) as one "
                       ".npz per sequence into OUT and report the keypoint error in cm.")
    sources(p)
    p.add_argument("--out", type=Path, default=None, help="folder for <sequence>.npz (optional)")
    p.set_defaults(func=_retarget)

    p = sub.add_parser("image", help="a strip of retargeted G1 frames beside the human keypoints (PNG)",
                       description="Retarget one sequence and draw evenly spaced frames: the human's keypoints (top) "
                       "and the G1 rendered in the retargeted pose (bottom), both seen from the side.")
    sources(p)
    p.add_argument("--sequence", default=None, help="the sequence whose name contains this (default: the first)")
    p.add_argument("--frames", type=int, default=6, help="frames in the strip")
    p.add_argument("--out", type=Path, default=Path("docs/images/human_motion.png"))
    p.set_defaults(func=_image)


def _setup_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def load_sources(args: argparse.Namespace):
    """The RawMotions named by --source (and --wheel, --sequences, --max-seconds)."""
    from omega0.data.human_motion import load_motions  # lazy: a command loads what it runs

    if args.sequences is not None and args.sequences < 1:
        raise UsageError(f"--sequences must be >= 1, got {args.sequences}")
    if args.max_seconds is not None and args.max_seconds <= 0:
        raise UsageError(f"--max-seconds must be > 0, got {args.max_seconds}")
    try:
        raws = load_motions(args.source, args.wheel)
    except FileNotFoundError as exc:
        if args.source == "holosoma":
            raise
        raise UsageError(f"--source: {exc}") from None
    raws = raws[: args.sequences] if args.sequences else raws
    if args.max_seconds is not None:
        from omega0.data.human_motion import RawMotion  # lazy: a command loads what it runs

        raws = [RawMotion(r.name, r.source, r.positions[: max(2, int(args.max_seconds * r.fps))], r.joint_names,
                          r.fps, r.up, r.height) for r in raws]
    return raws


def _replay(args: argparse.Namespace) -> int:
    _setup_logging()
    from omega0.sim.human_replay import ReplayConfig, replay_motions  # lazy: a command loads what it runs

    if args.out.exists():
        raise UsageError(f"--out {args.out} already exists")
    cfg = ReplayConfig(window_s=args.window_s, min_window_s=min(2.0, args.window_s),
                       max_keypoint_error=args.max_keypoint_error, max_joint_error=args.max_joint_error,
                       max_base_drift=args.max_base_drift, max_height_error=args.max_height_error,
                       controller_dir=str(args.controller) if args.controller else None, latent_source=args.latent)
    summary = replay_motions(load_sources(args), args.out, cfg)
    r = summary["discard_reasons"]
    print(f"{summary['sequences']} sequences, {summary['windows']} windows: {summary['kept']} kept "
          f"({summary['frames']} frames), {summary['discarded']} discarded "
          f"({', '.join(f'{k} {v}' for k, v in r.items())}); keypoint error {summary['keypoint_error_cm']:.1f} cm; "
          f"tracking error of kept windows {summary['tracking_error_rad']} rad -> {summary['out']}")
    for s in summary["per_sequence"]:
        print(f"  {s['name']}: {s['frames']} frames, keypoint error {s['keypoint_error_cm']:.1f} cm, "
              f"{s['kept']}/{s['windows']} windows kept")
    if args.json:
        print(json.dumps(summary))
    return 0 if summary["kept"] > 0 else 1


def _retarget(args: argparse.Namespace) -> int:
    _setup_logging()
    import numpy as np  # lazy: a command loads what it runs

    from omega0.data.human_motion import canonicalize  # lazy: a command loads what it runs
    from omega0.fileio import atomic_write  # lazy: a command loads what it runs
    from omega0.sim.retarget import Retargeter  # lazy: a command loads what it runs

    retargeter = Retargeter()
    rows = []
    for raw in load_sources(args):
        motion = canonicalize(raw)
        rt = retargeter.retarget(motion)
        err = rt.keypoint_error_cm()
        slip = rt.foot_slip[rt.contacts]
        rows.append({"name": rt.name, "source": rt.source, "frames": rt.frames,
                     "keypoint_error_cm": round(err["mean"], 2), "keypoint_error_cm_p95": round(err["p95"], 2),
                     "foot_slip_mm": round(float(slip.mean() * 1000), 3) if slip.size else 0.0,
                     "contact_fraction": [round(float(x), 3) for x in rt.contacts.mean(axis=0)]})
        print(f"{rt.name}: {rt.frames} frames, keypoint error {err['mean']:.1f} cm (p95 {err['p95']:.1f}), "
              f"planted-foot slip {rows[-1]['foot_slip_mm']:.2f} mm/frame")
        if args.out is not None:
            arrays = dict(joints=rt.joints.astype(np.float32), base=rt.base.astype(np.float32),
                          human_keypoints=rt.human.astype(np.float32), robot_keypoints=rt.robot.astype(np.float32),
                          contacts=rt.contacts, reference=rt.reference(), fps=np.float64(rt.fps))
            atomic_write(args.out / f"{rt.name}.npz", lambda tmp, a=arrays: np.savez(tmp, **a), suffix=".npz")
    summary = {"sequences": len(rows), "frames": int(sum(r["frames"] for r in rows)),
               "keypoint_error_cm": round(float(np.average([r["keypoint_error_cm"] for r in rows],
                                                           weights=[r["frames"] for r in rows])), 2),
               "per_sequence": rows}
    if args.json:
        print(json.dumps(summary))
    return 0


def _image(args: argparse.Namespace) -> int:
    _setup_logging()
    from PIL import Image  # lazy: a command loads what it runs

    from omega0.data.human_motion import canonicalize  # lazy: a command loads what it runs
    from omega0.fileio import atomic_write  # lazy: a command loads what it runs
    from omega0.sim.human_image import retarget_strip  # lazy: a command loads what it runs
    from omega0.sim.retarget import Retargeter  # lazy: a command loads what it runs

    raws = load_sources(args)
    raw = next((r for r in raws if args.sequence in r.name), None) if args.sequence else raws[0]
    if raw is None:
        raise UsageError(f"--sequence {args.sequence!r}: no sequence matches; have {[r.name for r in raws]}")
    rt = Retargeter().retarget(canonicalize(raw))
    strip = retarget_strip(rt, frames=args.frames)
    atomic_write(args.out, lambda tmp: Image.fromarray(strip).save(tmp, format="PNG", optimize=True), suffix=".png")
    print(f"wrote {args.out} ({raw.name}: {args.frames} frames; top: human keypoints, bottom: the retargeted G1)")
    if args.json:
        print(json.dumps({"out": str(args.out), "sequence": raw.name,
                          "keypoint_error_cm": rt.keypoint_error_cm()["mean"]}))
    return 0
