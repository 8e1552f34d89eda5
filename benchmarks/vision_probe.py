"""Does the `sim` preset's image encoder see the task objects? A linear probe on held-out layouts.

    .venv/bin/python benchmarks/vision_probe.py [--task pick_and_place] [--layouts 200]
        [--vision-init DIR] [--json]

For N layouts of a task (seeds S .. S+N-1) it renders the ego image at reset and reads the
task objects' positions (x, y in the robot's heading frame, from the simulator's state).
Ridge regression (regularization chosen by 5-fold cross-validation on the fitting split)
maps image features to those positions; R² is measured on the last 25 % of the layouts,
which the probe never saw. Features: the encoder's image tokens flattened (position kept
by token index) and, as a control, mean-pooled. Encoders: the preset's random init, and
with --vision-init a self-supervised one (`omega0 train vision`).

JSON keys: r2_random_tokens, r2_random_pooled, r2_pretrained_tokens, r2_pretrained_pooled
(mean R² over the targets), per_target (each target's R²), layouts, task.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

# The objects whose positions each task's policy must find (simulator body names).
TARGETS = {
    "pick_and_place": ("apple", "basket"),
    "wipe_table": ("table",),
    "put_apple_and_close_drawer": ("apple",),
    "put_clothes_into_bucket": ("bucket",),
}


def collect_layouts(task: str, n: int, seed: int):
    """(ego images (N, H, W, 3) uint8, targets (N, 2 * objects) in the heading frame, target names)."""
    from tqdm import tqdm

    from omega0.sim.collect import make_env

    env = make_env(task, render=True)
    images, targets = [], []
    try:
        for i in tqdm(range(n), desc=f"layouts {task}"):
            obs = env.reset(seed=seed + i)
            x, y, yaw, _ = env.world.base_pose()
            c, s = np.cos(yaw), np.sin(yaw)
            row = []
            for name in TARGETS[task]:
                dx, dy = env.world.body_pos(name)[:2] - np.array([x, y])
                row += [c * dx + s * dy, -s * dx + c * dy]  # world -> heading frame
            images.append(obs["observation.images.ego"])
            targets.append(row)
    finally:
        env.close()
    names = [f"{o}.{a}" for o in TARGETS[task] for a in ("x", "y")]
    return np.stack(images), np.asarray(targets, np.float64), names


def image_features(images: np.ndarray, vision_init: str | None) -> np.ndarray:
    """(N, tokens, dim) from the sim preset's image encoder (random init, or SSL weights)."""
    import torch

    from omega0.models import get_config
    from omega0.models.encoders import FrozenEncoders

    torch.manual_seed(0)
    cfg = get_config("sim")
    enc = FrozenEncoders(cfg.encoders, image_encoder="vjepa", use_vlm_prefix=False, use_video_queries=False)
    if vision_init:
        from omega0.training.vision import load_vision_init

        load_vision_init(enc.vjepa, vision_init)
    out = [enc.image(torch.as_tensor(images[i:i + 64])).numpy() for i in range(0, len(images), 64)]
    return np.concatenate(out).astype(np.float64)


def ridge_r2(X: np.ndarray, Y: np.ndarray, n_fit: int, alphas=(1e-2, 1e-1, 1, 10, 1e2, 1e3, 1e4)) -> np.ndarray:
    """Per-target R² on rows [n_fit:] of a ridge fitted on rows [:n_fit] (alpha by 5-fold CV)."""

    def fit_predict(Xa, Ya, Xb, alpha):
        mu, sd = Xa.mean(0), Xa.std(0) + 1e-8
        A, B = (Xa - mu) / sd, (Xb - mu) / sd
        ym = Ya.mean(0)
        K = A @ A.T  # dual form: features may outnumber layouts
        w = A.T @ np.linalg.solve(K + alpha * np.eye(len(A)), Ya - ym)
        return B @ w + ym

    Xf, Yf = X[:n_fit], Y[:n_fit]
    folds = np.array_split(np.arange(n_fit), 5)
    best, best_err = alphas[0], np.inf
    for a in alphas:
        err = 0.0
        for f in folds:
            keep = np.setdiff1d(np.arange(n_fit), f)
            err += float(((fit_predict(Xf[keep], Yf[keep], Xf[f], a) - Yf[f]) ** 2).sum())
        if err < best_err:
            best, best_err = a, err
    pred = fit_predict(Xf, Yf, X[n_fit:], best)
    Yt = Y[n_fit:]
    return 1.0 - ((pred - Yt) ** 2).sum(0) / ((Yt - Yt.mean(0)) ** 2).sum(0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pick_and_place", choices=sorted(TARGETS))
    ap.add_argument("--layouts", type=int, default=200)
    ap.add_argument("--seed", type=int, default=50_000, help="layout i uses seed SEED+i (unused by training data)")
    ap.add_argument("--vision-init", default=None, help="an `omega0 train vision` output dir to compare")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import torch

    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    images, Y, names = collect_layouts(args.task, args.layouts, args.seed)
    n_fit = int(0.75 * len(Y))
    report: dict = {"task": args.task, "layouts": len(Y), "held_out": len(Y) - n_fit, "per_target": {}}
    variants = [("random", None)] + ([("pretrained", args.vision_init)] if args.vision_init else [])
    print(f"{'encoder':<11} {'features':<8} " + " ".join(f"{n:>10}" for n in names) + f" {'mean R²':>8}")
    for label, init in variants:
        F = image_features(images, init)
        for kind, X in (("tokens", F.reshape(len(F), -1)), ("pooled", F.mean(1))):
            r2 = ridge_r2(X, Y, n_fit)
            report[f"r2_{label}_{kind}"] = float(r2.mean())
            report["per_target"][f"{label}_{kind}"] = dict(zip(names, map(float, r2), strict=True))
            print(f"{label:<11} {kind:<8} " + " ".join(f"{v:>10.3f}" for v in r2) + f" {r2.mean():>8.3f}")
    if args.json:
        print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
