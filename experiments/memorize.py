"""The memorization gate: can the `sim` recipe learn ONE pick_and_place episode, conditionally?

    .venv/bin/python experiments/memorize.py [--seed 20000] [--steps 1500] [--action-noise 0.08] [--json]

A policy that cannot memorize one demonstration cannot learn a benchmark. This records one
expert episode (seed S; with the shipped recipe's DART noise on the executed latent, so the
episode also shows how to come back to its path), builds its frozen-feature caches, trains
Stage 3 on it, then checks
  - the x0 error at high noise (t in [900, 999]) on the episode's own frames, the part of
    x0 that can only come from the condition (`omega0.models.diagnostics`), against the
    predict-the-mean baseline: the gate asks for < 0.1 (normalized latent units);
  - the checkpoint replayed closed loop on the episode's seed (`omega0 eval rollout`
    machinery, simulated delay 0): does it solve the task it was shown?

JSON keys: x0_error_high_noise, baseline_mean, sampled_chunk_mse, success, stages, steps,
train_seconds, seed. Exit code 0 whatever the result (a benchmark, not a test).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from omega0.threads import pin_threads

pin_threads(None, gl=True)
TASK = "pick_and_place"
EGO = "observation.images.ego"


def omega0(*args: str) -> None:
    cmd = [sys.executable, "-m", "omega0.cli", *args]
    print("$ omega0 " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=20_000, help="the episode's layout seed (also the rollout's)")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--action-noise", type=float, default=0.08, help="collect's DART noise (0: a clean episode)")
    ap.add_argument("--vision-init", default=None, help="V-JEPA weights from `omega0 train vision` (default: shipped)")
    ap.add_argument("--out", default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from omega0.sim.assets import shipped_vision_dir

    vision = args.vision_init or (str(shipped_vision_dir()) if shipped_vision_dir().is_dir() else None)
    work = Path(args.out or tempfile.mkdtemp(prefix="omega0-memorize-"))
    data, run = work / "data", work / "run"
    if not data.exists():
        omega0("sim", "collect", "--task", TASK, "--episodes", "1", "--seed", str(args.seed), "--out", str(data),
               "--workers", "1", "--no-replay-check", "--action-noise", str(args.action_noise))
    overrides = [f"vision_init={vision}"] if vision else []
    omega0("cache", "build", "--dataset", str(data), "--encoder", "all", "--config", "sim", "--views", EGO, *overrides)
    t0 = time.perf_counter()
    omega0("train", "stage3", "--config", "sim", "--dataset", str(data), "--out", str(run), "--steps", str(args.steps),
           f"lr={args.lr}", "val_episodes=0", "save_every=0", *overrides)
    train_s = time.perf_counter() - t0

    from omega0.eval.offline import offline_report
    from omega0.eval.rollout import RolloutConfig, run_trials
    from omega0.models import Omega0Policy
    from omega0.training.checkpoint import latest_checkpoint

    ckpt = latest_checkpoint(run)
    policy = Omega0Policy.from_pretrained(ckpt).eval()
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
    rep = offline_report(policy, data, {"train": [0]}, batches=0, samples=1, seed=0)["groups"]["train"]
    results, extras = run_trials(RolloutConfig(policy="checkpoint", tasks=(TASK,), trials=1, seed=args.seed,
                                               checkpoint=str(ckpt), video=False), progress=False)
    stages = list(results[0].completed)
    out = {"seed": args.seed, "steps": args.steps, "action_noise": args.action_noise,
           "train_seconds": round(train_s, 1),
           "x0_error_high_noise": rep["x0_high_noise"]["latent"], "baseline_mean": rep["baseline_mean"]["latent"],
           "sampled_chunk_mse": rep["sampled_chunk"]["latent"], "success": bool(all(stages)), "stages": stages,
           "rollout_steps": extras[TASK]["steps"][0], "checkpoint": str(ckpt)}
    print(f"\n{'metric':<34} {'value':>10}")
    for k in ("x0_error_high_noise", "baseline_mean", "sampled_chunk_mse"):
        print(f"{k:<34} {out[k]:>10.4f}")
    print(f"{'gate: x0 at high noise < 0.1':<34} {str(out['x0_error_high_noise'] < 0.1):>10}")
    print(f"{'closed loop on the seed: success':<34} {str(out['success']):>10}  stages {stages}")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
