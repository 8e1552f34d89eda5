"""Does the `sim` image encoder see where the task objects are? Linear and MLP probes on held-out layouts.

    .venv/bin/python experiments/vision_probe.py --labels FRAMES.npz [--labels ...] [--vision-init DIR]
        [--val-share 0.15] [--json]

FRAMES are `omega0 sim object-labels` files: frames from expert episodes (the robot walking,
reaching, carrying) with each task object's position in the robot's heading frame. Each file's
seeds are split as `omega0 train vision --labels` splits them (the last `--val-share` of the seeds,
default: the share recorded in DIR/vision_ssl.json, are held out), so an encoder trained on the
same files never saw the probe's test layouts. On the frozen encoder's image tokens, flattened:

- linear probe: ridge regression (its regularization by 5-fold CV on the fitting frames, folds by layout);
- MLP probe: one hidden layer of 256, Adam, trained on the fitting frames only.

R² is per object on the held-out frames, its x, y and z pooled (1 - SSE / SST summed over the three).
Encoders: the `sim` preset's random init, and with --vision-init an `omega0 train vision` output.

JSON keys: results[encoder][task/view] = {linear_r2, mlp_r2, per_object: {body: {linear, mlp}}},
min_object_r2[encoder] (the worst object over every task and view, linear and MLP), frames.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def image_features(images: np.ndarray, vision_init: str | None) -> np.ndarray:
    """(N, tokens * dim) flattened tokens of the sim preset's image encoder."""
    import torch

    from omega0.models import get_config
    from omega0.models.encoders import FrozenEncoders

    torch.manual_seed(0)
    enc = FrozenEncoders(get_config("sim").encoders, image_encoder="vjepa", use_vlm_prefix=False,
                         use_video_queries=False)
    if vision_init:
        from omega0.training.vision import load_vision_init

        load_vision_init(enc.vjepa, vision_init)
    with torch.no_grad():
        out = [enc.image(torch.as_tensor(images[i:i + 128])).numpy() for i in range(0, len(images), 128)]
    F = np.concatenate(out).astype(np.float64)
    return F.reshape(len(F), -1)


def object_r2(pred: np.ndarray, y: np.ndarray, objects: int) -> np.ndarray:
    """(objects,) R² of each object's position, its x, y, z pooled (1 - SSE / SST over the three): a
    coordinate that barely moves (a table's height below the pelvis) neither dominates nor vanishes."""
    sse = ((pred - y) ** 2).sum(0).reshape(objects, 3).sum(1)
    sst = ((y - y.mean(0)) ** 2).sum(0).reshape(objects, 3).sum(1)
    return np.where(sst > 1e-8, 1.0 - sse / np.maximum(sst, 1e-12), np.nan)


def ridge_predict(Xf, Yf, Xt, groups, alphas=(1, 10, 1e2, 1e3, 1e4, 1e5)) -> np.ndarray:
    """Ridge in the dual (features outnumber frames), alpha by 5-fold CV on the fitting frames, the folds
    split by layout (`groups`: the seeds), so that no fold scores frames of a layout it was fitted on."""
    mu, sd = Xf.mean(0), Xf.std(0) + 1e-8
    A, B = (Xf - mu) / sd, (Xt - mu) / sd
    ym = Yf.mean(0)

    def fit(idx_fit, alpha):
        K = A[idx_fit] @ A[idx_fit].T
        return A[idx_fit].T @ np.linalg.solve(K + alpha * np.eye(len(idx_fit)), Yf[idx_fit] - ym)

    n = len(A)
    uniq = np.random.default_rng(0).permutation(np.unique(groups))
    folds = [np.flatnonzero(np.isin(groups, g)) for g in np.array_split(uniq, 5)]
    best, best_err = alphas[0], np.inf
    for a in alphas:
        err = sum(float(((A[f] @ fit(np.setdiff1d(np.arange(n), f), a) + ym - Yf[f]) ** 2).sum()) for f in folds)
        if err < best_err:
            best, best_err = a, err
    return B @ fit(np.arange(n), best) + ym


def mlp_predict(Xf, Yf, Xt, hidden: int = 256, steps: int = 1500, seed: int = 0) -> np.ndarray:
    import torch

    torch.manual_seed(seed)
    mu, sd = Xf.mean(0), Xf.std(0) + 1e-8
    ym, ys = Yf.mean(0), Yf.std(0) + 1e-8
    A = torch.tensor((Xf - mu) / sd, dtype=torch.float32)
    Y = torch.tensor((Yf - ym) / ys, dtype=torch.float32)
    net = torch.nn.Sequential(torch.nn.Dropout(0.2), torch.nn.Linear(A.shape[1], hidden), torch.nn.GELU(),
                              torch.nn.Linear(hidden, Y.shape[1]))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        idx = torch.randint(0, len(A), (min(256, len(A)),), generator=g)
        loss = ((net(A[idx]) - Y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        return net(torch.tensor((Xt - mu) / sd, dtype=torch.float32)).numpy() * ys + ym


def split(seeds: np.ndarray, val_share: float) -> np.ndarray:
    """True for frames of the held-out seeds: the last `val_share` of the sorted unique seeds."""
    uniq = np.unique(seeds)
    n_val = max(1, int(round(val_share * len(uniq))))
    return np.isin(seeds, uniq[len(uniq) - n_val:])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--labels", action="append", required=True, help="an `omega0 sim object-labels` file")
    ap.add_argument("--vision-init", default=None, help="an `omega0 train vision` output dir to compare")
    ap.add_argument("--val-share", type=float, default=None)
    ap.add_argument("--no-mlp", action="store_true")
    ap.add_argument("--mlp-steps", type=int, default=1500)
    ap.add_argument("--max-fit", type=int, default=2000,
                    help="fit each probe on at most this many of the fitting frames (evenly spaced; the dual ridge "
                         "solves an n x n system per fold and alpha)")
    ap.add_argument("--random-linear-only", action="store_true", help="the random-init control without the MLP probe")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
    from omega0.data.object_labels import load_labels

    torch.set_num_threads(max(1, int(os.environ.get("OMP_NUM_THREADS", "1"))))
    val_share = args.val_share
    if val_share is None and args.vision_init:
        rec = Path(args.vision_init) / "vision_ssl.json"
        val_share = json.loads(rec.read_text())["config"].get("label_val_share") if rec.exists() else None
    val_share = 0.15 if val_share is None else val_share
    encoders = [("random", None)] + ([("trained", args.vision_init)] if args.vision_init else [])
    report: dict = {"val_share": val_share, "results": {e: {} for e, _ in encoders}, "frames": {}}
    for path in args.labels:
        frames = load_labels(path)
        held = split(frames.seeds, val_share)
        Y = frames.positions.reshape(len(frames.positions), -1).astype(np.float64)
        for view in (v for v in (IMAGE_EGO, IMAGE_EXO) if v in frames.images):
            key = f"{frames.task}/{view.rsplit('.', 1)[-1]}"
            report["frames"][key] = {"fit": int(min(args.max_fit, (~held).sum())), "held_out": int(held.sum())}
            for name, init in encoders:
                X = image_features(frames.images[view], init)
                fit = np.flatnonzero(~held)
                fit = fit[np.linspace(0, len(fit) - 1, min(args.max_fit, len(fit))).astype(int)]
                preds = {"linear": ridge_predict(X[fit], Y[fit], X[held], frames.seeds[fit])}
                if not args.no_mlp and not (name == "random" and args.random_linear_only):
                    preds["mlp"] = mlp_predict(X[fit], Y[fit], X[held], steps=args.mlp_steps)
                per_obj: dict = {}
                for kind, p in preds.items():
                    scores = object_r2(p, Y[held], len(frames.bodies))
                    for b, v in zip(frames.bodies, scores, strict=True):
                        per_obj.setdefault(b, {})[kind] = float(v) if np.isfinite(v) else None
                row = {f"{k}_r2": float(np.nanmean([v[k] for v in per_obj.values() if v[k] is not None]))
                       for k in preds}
                row["per_object"] = per_obj
                report["results"][name][key] = row
                objs = " ".join(f"{b}={v['linear']:.2f}/{v.get('mlp', float('nan')):.2f}" for b, v in per_obj.items()
                                if v["linear"] is not None)
                print(f"{name:<8} {key:<36} linear {row['linear_r2']:.3f}  mlp {row.get('mlp_r2', float('nan')):.3f}"
                      f"   {objs}", flush=True)
    report["min_object_r2"] = {
        name: {kind: min((v[kind] for row in res.values() for v in row["per_object"].values()
                          if v.get(kind) is not None), default=None) for kind in ("linear", "mlp")}
        for name, res in report["results"].items()}
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
