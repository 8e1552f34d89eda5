"""Diffusion Policy's target: can the U-Net memorize a toy batch when it predicts the noise, or x0?

    .venv/bin/python experiments/dp_prediction.py [--preset sim] [--steps 300] [--batch 8] [--json]

Both targets train the same network, from the same weights, on the same batch: B smooth
normalized chunks (sines of random phase and frequency, |a| <= 1.5) with random images and
states, AdamW at lr 1e-3, one thread. After training each one samples the batch's chunks by
DDIM (the policy's own sampler, fixed noise) and reports the sampled chunk's MSE to the
targets beside predicting 0 (the mean). A policy that cannot reproduce a batch it was trained
on cannot act; this is the control that located why the `sim` DP baseline's chunks stayed at
its clip bound (epsilon: x0 = (z - sqrt(1 - abar) eps_hat) / sqrt(abar) scales the U-Net's error
by 2,000 at DDIM's first step).

JSON keys: rows (prediction, final_loss, sampled_chunk_mse, max_abs_action, train_seconds),
mean_baseline_mse, preset, steps, batch. Exit code 0 whatever the result (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from omega0.data.keys import ACTION, IMAGE_EGO, STATE, TASK
from omega0.data.normalize import NormStats
from omega0.embodiment import get_embodiment
from omega0.models.baselines import get_baseline_config, make_baseline


def toy_batch(B: int, size: int, state_dim: int, action_dim: int, horizon: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t = torch.linspace(0, 1, horizon)[None, :, None]
    phase = torch.rand(B, 1, action_dim, generator=g) * 2 * np.pi
    freq = 1 + 2 * torch.rand(B, 1, action_dim, generator=g)
    return {IMAGE_EGO: torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g),
            STATE: torch.randn(B, state_dim, generator=g), ACTION: 1.5 * torch.sin(3 * freq * t + phase),
            "action_is_pad": torch.zeros(B, horizon, dtype=torch.bool), TASK: ["toy"] * B}


def run(prediction: str, preset: str, steps: int, B: int) -> tuple[dict, float]:
    """(the row, predicting-the-mean's MSE on the same batch)."""
    emb = get_embodiment("g1_dex3")
    rng = np.random.default_rng(0)
    action = rng.normal(size=(200, emb.action_dim)).astype(np.float32)
    action[:, 64:] = rng.uniform(0, 1, size=(200, 2))
    norm = NormStats.from_arrays(rng.normal(size=(200, emb.state_dim)).astype(np.float32), action, emb.name)
    torch.manual_seed(0)
    policy = make_baseline("dp", get_baseline_config("dp", preset, prediction=prediction), norm)
    cfg = policy.config
    batch = toy_batch(B, cfg.image_size, emb.state_dim, emb.action_dim, cfg.horizon)
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-3)
    t0 = time.perf_counter()
    policy.train()
    for _ in range(steps):
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - t0
    policy.eval()
    obs = {k: v for k, v in batch.items() if k not in (ACTION, "action_is_pad")}
    noise = torch.randn(B, cfg.horizon, emb.action_dim, generator=torch.Generator().manual_seed(1))
    chunk = policy.sample_actions(obs, noise=noise)
    row = {"prediction": prediction, "final_loss": float(loss.detach()), "train_seconds": round(seconds, 1),
           "sampled_chunk_mse": float(((chunk - batch[ACTION]) ** 2).mean()),
           "max_abs_action": float(chunk.abs().max())}
    return row, float((batch[ACTION] ** 2).mean())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="sim", choices=("tiny", "sim", "full"))
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    (eps_row, mean_mse), (x0_row, _) = (run(p, args.preset, args.steps, args.batch) for p in ("epsilon", "sample"))
    rows = [eps_row, x0_row]
    out = {"rows": rows, "mean_baseline_mse": mean_mse, "preset": args.preset, "steps": args.steps,
           "batch": args.batch}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"DP `{args.preset}`, {args.steps} steps on {args.batch} toy chunks (predict the mean: {mean_mse:.3f})")
    print(f"{'prediction':<10} {'final loss':>10} {'sampled MSE':>12} {'max |a|':>8} {'train s':>8}")
    for r in rows:
        print(f"{r['prediction']:<10} {r['final_loss']:>10.4f} {r['sampled_chunk_mse']:>12.4f} "
              f"{r['max_abs_action']:>8.2f} {r['train_seconds']:>8.1f}")
    eps, x0 = rows[0]["sampled_chunk_mse"], rows[1]["sampled_chunk_mse"]
    print(f"ratio epsilon / sample sampled MSE: {eps / max(x0, 1e-12):.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
