"""Dataset loader throughput: frames/s of OmegaDataset through make_dataloader.

A synthetic ω-HOME dataset (omega0.data.synth: --episodes x --frames at --size, all three views)
is written to a temporary directory, then read for --seconds per setting with batch size
--batch, horizon 25 and 8 future frames of the ego view (the Stage-2/3 sample), shuffled
(random access: each sample seeks) and sequential, at num_workers 0 and 2. One frame = one
training sample (current views + state + action chunk + future frames). Ratios are measured
in this one run; on 2 shared cores the absolute numbers move with the machine's load.

    python benchmarks/data_loader.py [--json] [--episodes 8] [--frames 150] [--size 96]
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

pin_threads(1)

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from omega0.data import OmegaDataset, make_dataloader  # noqa: E402
from omega0.data.keys import IMAGE_EGO  # noqa: E402
from omega0.data.synth import write_synthetic  # noqa: E402


def measure(ds, batch: int, workers: int, shuffle: bool, seconds: float) -> float:
    dl = make_dataloader(ds, batch_size=batch, shuffle=shuffle, num_workers=workers, seed=0)
    it = iter(dl)
    next(it)  # worker start-up and first decodes are not throughput
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        try:
            b = next(it)
        except StopIteration:
            it = iter(dl)
            continue
        n += len(b["index"])
    dt = time.perf_counter() - t0
    del it, dl
    return n / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=4.0, help="measuring time per setting")
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        t0 = time.perf_counter()
        write_synthetic(root, episodes=args.episodes, frames=args.frames, image_size=(args.size, args.size),
                        vary_length=False)
        write_s = time.perf_counter() - t0
        ds = OmegaDataset(root, horizon=25, future_frames=8, views=(IMAGE_EGO,))
        rows = []
        for shuffle in (True, False):
            for workers in (0, 2):
                fps = measure(ds, args.batch, workers, shuffle, args.seconds)
                rows.append({"access": "shuffled" if shuffle else "sequential", "num_workers": workers,
                             "frames_per_s": fps})
    base = {r["access"]: r["frames_per_s"] for r in rows if r["num_workers"] == 0}
    print(f"dataset: {args.episodes} episodes x {args.frames} frames, {args.size}x{args.size}, 3 views; written in "
          f"{write_s:.1f} s "
          f"({args.episodes * args.frames / write_s:.0f} frames/s incl. encoding)")
    print(f"sample: ego view + 8 future frames + state + action chunk (H=25); batch {args.batch}; cpu_count "
          f"{os.cpu_count()}")
    print(f"{'access':<12}{'workers':>8}{'frames/s':>12}{'vs 0 workers':>14}")
    for r in rows:
        speedup = r["frames_per_s"] / base[r["access"]]
        print(f"{r['access']:<12}{r['num_workers']:>8}{r['frames_per_s']:>12.0f}{speedup:>13.2f}x")
    if args.json:
        best = max(r["frames_per_s"] for r in rows if r["access"] == "shuffled")
        print(json.dumps({"frames_per_s": best, "write_frames_per_s": args.episodes * args.frames / write_s,
                          "rows": rows}))


if __name__ == "__main__":
    main()
