"""Feature-cache build throughput (rows/s) of each frozen encoder, and how far the streamed Wan
targets are from the per-row ones.

    nice -n 19 .venv/bin/python benchmarks/cache.py [--json] [--config sim] [--episodes 2] [--frames 60] [--repeats 2]

A synthetic dataset (omega0.data.synth: --episodes x --frames, ego view) is written to a
temporary directory, then `build_cache` (what `omega0 cache build` runs) builds each cache the
--config preset's policy uses, timed end to end (decoding, encoding, writing; the fastest of
--repeats builds): one row = one
frame x view (T5: one instruction). Wan is built twice: `--wan-mode reference` (each row's own
window o_t..o_t+K through the VAE, the path before streaming) and `--wan-mode stream` (each
episode once; see omega0.models.image_encoders). The two caches are then compared on the
targets valid in both (mask True; the masks must be equal):

    target_rel_l2       ||stream - reference|| / ||reference|| over all valid targets
    rel_l2_row0         the same over each episode's row 0 (exact by construction: ~1e-7)
    rel_l2_phase        per row phase t mod 4
    shift1_rel_l2       ||ref(t+1) - ref(t)|| / ||ref(t)||: how far a one-frame shift of the
                        window moves the reference target, the scale to read target_rel_l2 against

The sim encoders are random-init small configs (no pretrained weights here), so the timings
are those of the architectures and the rel-L2 that of random Wan weights. On 2 shared cores
the absolute numbers move with the machine's load; the ratio is measured in one run.
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

pin_threads(1)

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402

from omega0.data import DatasetMeta, NormStats  # noqa: E402
from omega0.data.keys import IMAGE_EGO  # noqa: E402
from omega0.data.synth import write_synthetic  # noqa: E402
from omega0.training.cache import (  # noqa: E402
    ENCODERS,
    FINGERPRINT_NAME,
    FeatureCache,
    build_cache,
    policy_cache_spec,
)


def timed_build(root: Path, spec, repeats: int) -> tuple[Path, float]:
    """The fastest of `repeats` full builds (the first also pays one-time kernel set-up)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        path = build_cache(root, spec, batch_size=16, overwrite=True, progress=False)
        best = min(best, time.perf_counter() - t0)
    return path, best


def compare(root: Path, fp: str, K: int, view: str) -> dict:
    """Relative L2 of the streamed against the reference wan targets (valid ones), with breakdowns."""
    meta = DatasetMeta.load(root)
    ref = FeatureCache(root, "wan", fp, K, wan_mode="reference")
    st = FeatureCache(root, "wan", fp, K, wan_mode="stream")
    num = {"all": 0.0, "row0": 0.0, 0: 0.0, 1: 0.0, 2: 0.0, 3: 0.0, "shift1": 0.0}
    den = dict.fromkeys(num, 0.0)
    masks_equal, shapes_equal = True, True
    for ep in meta.episodes:
        a, b = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        prev = None
        for f in range(a, b):
            r, s = ref.row(f, view), st.row(f, view)
            shapes_equal &= all(r[k].shape == s[k].shape and r[k].dtype == s[k].dtype for k in r)
            m = r["features.future_mask"]
            masks_equal &= bool(torch.equal(m, s["features.future_mask"]))
            zr, zs = r["features.future"][:, m], s["features.future"][:, m]  # (16, valid, h, w)
            d2, n2 = float((zs - zr).pow(2).sum()), float(zr.pow(2).sum())
            for k in ("all", (f - a) % 4) + (("row0",) if f == a else ()):
                num[k] += d2
                den[k] += n2
            if prev is not None:  # one-frame shift of the reference window, on targets valid in both
                pz, pm = prev
                both = pm & m
                num["shift1"] += float((r["features.future"][:, both] - pz[:, both]).pow(2).sum())
                den["shift1"] += float(pz[:, both].pow(2).sum())
            prev = (r["features.future"], m)
    rel = {k: (num[k] / den[k]) ** 0.5 if den[k] else float("nan") for k in num}
    return {"target_rel_l2": rel["all"], "rel_l2_row0": rel["row0"], "rel_l2_phase": [rel[p] for p in range(4)],
            "shift1_rel_l2": rel["shift1"], "masks_equal": masks_equal, "shapes_equal": shapes_equal}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--config", default="sim", help="training preset whose policy's encoders to time (default sim)")
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2, help="builds per cache; the fastest is reported")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    logging.disable(logging.INFO)
    from omega0.training.config import resolve_config
    from omega0.training.recipes import build_policy

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        write_synthetic(root, episodes=args.episodes, frames=args.frames, image_size=(args.size, args.size),
                        views=(IMAGE_EGO,), seed=0)
        meta = DatasetMeta.load(root)
        policy = build_policy(resolve_config(args.config, "stage2", []), NormStats.from_dataset(root)).eval()
        fps = policy.encoder_fingerprints()
        K = int(policy.config.future_frames)
        views = (IMAGE_EGO,)
        rows = []
        for enc in ENCODERS:
            if FINGERPRINT_NAME[enc] not in fps:
                continue
            modes = ("reference", "stream") if enc == "wan" else ("",)
            for mode in modes:
                spec = policy_cache_spec(policy, enc, views, wan_mode=mode or "stream")
                _, dt = timed_build(root, spec, args.repeats)
                n = len({str(e["task"]) for e in meta.episodes} | set(meta.tasks or [])) if enc == "t5" \
                    else meta.num_frames * len(views)
                rows.append({"encoder": enc, "mode": mode, "rows": n, "seconds": dt, "rows_per_s": n / dt})
        by = {(r["encoder"], r["mode"]): r["rows_per_s"] for r in rows}
        cmp = compare(root, fps["future"], K, IMAGE_EGO) if ("wan", "stream") in by else {}
    print(f"dataset: {args.episodes} episodes, {meta.num_frames} frames, {args.size}x{args.size}, ego view; "
          f"preset {args.config}; K={K}; threads {args.threads}; cpu_count {os.cpu_count()}")
    print(f"{'cache':<18}{'rows':>7}{'seconds':>10}{'rows/s':>10}")
    for r in rows:
        name = r["encoder"] + (f" ({r['mode']})" if r["mode"] else "")
        print(f"{name:<18}{r['rows']:>7}{r['seconds']:>10.2f}{r['rows_per_s']:>10.1f}")
    out = {}
    if cmp:
        speedup = by[("wan", "stream")] / by[("wan", "reference")]
        print(f"wan stream / reference: {speedup:.1f}x rows/s")
        print(f"streamed vs reference targets (valid ones): rel L2 {cmp['target_rel_l2']:.4f}; "
              f"row 0 of each episode {cmp['rel_l2_row0']:.2e}; by t mod 4 "
              + " ".join(f"{v:.4f}" for v in cmp["rel_l2_phase"])
              + f"; one-frame shift of the reference window {cmp['shift1_rel_l2']:.4f}; "
              f"masks equal: {cmp['masks_equal']}, shapes equal: {cmp['shapes_equal']}")
        out = {"wan_rows_per_s_reference": by[("wan", "reference")], "wan_rows_per_s": by[("wan", "stream")],
               "speedup": speedup, **cmp}
    for enc in ("vjepa", "t5", "vlm"):
        if (enc, "") in by:
            out[f"{enc}_rows_per_s"] = by[(enc, "")]
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
