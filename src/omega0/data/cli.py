"""`omega0 data ...`: write, validate, inspect and describe ω-HOME datasets."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from omega0.cli_support import add_group, bounded, error_line


def register(subparsers, name: str, help_text: str) -> None:
    _, sub = add_group(subparsers, name, help_text)

    p = sub.add_parser("synth", help="write a synthetic dataset with every modality", description=_synth.__doc__)
    p.add_argument("--out", required=True, help="directory to create (must not hold a dataset)")
    p.add_argument("--episodes", type=bounded(int, 1, 10**6), required=True, help="number of episodes")
    p.add_argument("--frames", type=bounded(int, 1, 10**6), default=60,
                   help="mean frames per episode (default 60; lengths vary +-25%%)")
    p.add_argument("--fixed-length", action="store_true", help="every episode has exactly --frames frames")
    p.add_argument("--embodiment", default="g1_dex3", help="embodiment name (default g1_dex3)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--image-size", type=bounded(int, 8, 4096), nargs=2, default=(96, 96), metavar=("H", "W"),
                   help="image size (default 96 96)")
    p.add_argument("--views", default="ego,exo,exo_depth",
                   help="comma-separated views among ego, exo, exo_depth (default all)")
    p.add_argument("--no-smpl", action="store_true", help="leave out the SMPL human-motion feature")
    p.set_defaults(func=_synth)

    p = sub.add_parser("validate", help="check a dataset and report every problem (exit 1 on any error)",
                       description=_validate.__doc__)
    p.add_argument("root", metavar="DIR")
    p.add_argument("--embodiment", help="embodiment, for datasets whose info.json lacks one")
    p.add_argument("--no-videos", action="store_true", help="skip the video frame checks")
    p.add_argument("--decode", action="store_true",
                   help="decode every video frame (slower; by default a sample of keyframe groups per file is decoded)")
    p.add_argument("--sample-groups", type=bounded(int, 0, 10**6), default=8, metavar="N",
                   help="keyframe groups decoded per video file without --decode (default 8; 0: read only the packet "
                        "index)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=_validate)

    p = sub.add_parser("stats", help="compute feature statistics into meta/stats.json", description=_stats.__doc__)
    p.add_argument("root", metavar="DIR")
    p.add_argument("--embodiment", help="embodiment, for datasets whose info.json lacks one")
    p.add_argument("--norm-stats", metavar="FILE", help="also write the policy's NormStats JSON here")
    p.set_defaults(func=_stats)

    p = sub.add_parser("info", help="print a summary of a dataset", description=_info.__doc__)
    p.add_argument("root", metavar="DIR")
    p.add_argument("--embodiment", help="embodiment, for datasets whose info.json lacks one")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_info)

    add_merge_parser(sub)


def add_merge_parser(sub, help_text: str = "merge ω-HOME datasets into a new one") -> None:
    """`merge OUT IN...` (in `omega0 data`, and in `omega0 sim` as an alias)."""
    p = sub.add_parser("merge", help=help_text, description=_merge.__doc__)
    p.add_argument("out", type=Path, metavar="OUT", help="output dataset directory (created; must not exist)")
    p.add_argument("inputs", type=Path, metavar="IN", nargs="+", help="input dataset directories")
    p.set_defaults(func=_merge)


_VIEW_BY_NAME = {"ego": "observation.images.ego", "exo": "observation.images.exo", "exo_depth": "observation.depth.exo"}


def _synth(args) -> int:
    """Write a synthetic ω-HOME dataset (smooth random trajectories, rendered moving shapes, depth,
    SMPL, tasks and stage marks). It passes `omega0 data validate`."""
    from omega0.data.synth import write_synthetic  # lazy: a command loads what it runs

    names = [v.strip() for v in args.views.split(",") if v.strip()]
    unknown = [v for v in names if v not in _VIEW_BY_NAME]
    if unknown:
        print(f"omega0 data synth: unknown views {unknown}; choose from {sorted(_VIEW_BY_NAME)}", file=sys.stderr)
        return 2
    try:
        out = write_synthetic(
            args.out, episodes=args.episodes, frames=args.frames, embodiment=args.embodiment, seed=args.seed,
            image_size=tuple(args.image_size), views=tuple(_VIEW_BY_NAME[v] for v in names), has_smpl=not args.no_smpl,
            vary_length=not args.fixed_length,
        )
    except (ValueError, KeyError, FileExistsError) as exc:
        print(f"omega0 data synth: {error_line(exc)}", file=sys.stderr)
        return 2
    from omega0.data.format import DatasetMeta  # lazy: a command loads what it runs

    meta = DatasetMeta.load(out)
    print(f"wrote {meta.num_episodes} episodes, {meta.num_frames} frames to {out}")
    return 0


def _validate(args) -> int:
    """Check schema, dimensions, NaN/inf, hand commands in [0, 1], timestamps at the declared fps and
    frame counts between parquet and videos. Every problem is listed with its file, episode, frames
    and field; the exit status is 1 if there is any error."""
    from omega0.data.validate import validate_dataset  # lazy: a command loads what it runs

    rep = validate_dataset(args.root, embodiment=args.embodiment, check_videos=not args.no_videos, decode=args.decode,
                           sample_groups=args.sample_groups)
    print(json.dumps(rep.to_dict(), indent=2) if args.json else rep.format())
    return 0 if rep.ok else 1


def _stats(args) -> int:
    """Stream the dataset into per-feature min/max/mean/std/count and q01..q99 (meta/stats.json)."""
    from omega0.data.format import DatasetError  # lazy: a command loads what it runs
    from omega0.data.stats import write_stats  # lazy: a command loads what it runs

    try:
        path = write_stats(args.root, embodiment=args.embodiment)
        print(f"wrote {path}")
        if args.norm_stats:
            from omega0.data.normalize import NormStats  # lazy: a command loads what it runs

            ns = NormStats.from_dataset(args.root, embodiment=args.embodiment)
            ns.save(args.norm_stats)
            print(f"wrote {args.norm_stats} (fingerprint {ns.fingerprint()[:16]})")
    except (DatasetError, OSError, ValueError) as exc:
        print(f"omega0 data stats: {error_line(exc)}", file=sys.stderr)
        return 2
    return 0


def _info(args) -> int:
    """Summarize a dataset: format, embodiment, fps, episodes, frames, views, tasks."""
    from omega0.data.format import DatasetError, DatasetMeta  # lazy: a command loads what it runs

    try:
        meta = DatasetMeta.load(args.root, embodiment=args.embodiment)
    except (DatasetError, OSError, KeyError) as exc:
        print(f"omega0 data info: {error_line(exc)}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({
            "root": str(meta.root), "codebase_version": meta.info.get("codebase_version"),
            "embodiment": meta.embodiment.name,
            "fps": meta.fps, "episodes": meta.num_episodes, "frames": meta.num_frames, "views": list(meta.views),
            "has_smpl": meta.has_smpl, "tasks": meta.tasks, "warnings": meta.warnings,
        }, indent=2))
    else:
        print(meta.summary())
    return 0


def _merge(args) -> int:
    """Append every episode of the input datasets, in order, to a new dataset OUT. The inputs must
    agree on embodiment, fps, views, image size and SMPL; episodes keep their task strings and stage marks."""
    from omega0.data.merge import merge_datasets  # lazy: a command loads what it runs

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    n = merge_datasets(args.out, args.inputs)
    print(f"merged {n} episodes from {len(args.inputs)} datasets -> {args.out}")
    return 0
