"""How predictable is the simulator's controller latent, and how much error does its decoder forgive?

    .venv/bin/python experiments/latent.py --dataset DIR --seed S [--episodes 8] [--json]

DIR is a one-task dataset named after its task, recorded with `omega0 sim collect --seed S`
(episode i has layout seed S+i: every expert episode succeeded, none was dropped; a failed
noise-free replay says they do not line up).

On a recorded dataset (`omega0 sim collect`), in normalized units (the policy's: mean-std per
latent dim over the dataset):
  - smoothness: RMS of the first and second differences of the latent over time, and the
    lag-8 error E|z_{t+8} - z_t|² (what a chunk must predict beyond the executed K = 8 steps);
  - range: the largest |z| (the safety guard's latent limit must admit it);
  - tolerance: each episode's recorded actions replayed open loop through the codec, with
    white Gaussian noise of standard deviation sigma added to the normalized latent dims at
    every step, the last action held 1.5 s more (the recording ends on the frame its last
    stage latched; a perturbed replay may need a few frames longer); success rate per sigma. A
    policy's latent errors must stay below the sigma at which replay starts failing.

JSON keys: first_diff_rms, second_diff_rms, lag8_mse, max_abs, replay_success (sigma -> rate),
episodes, task.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from omega0.threads import pin_threads

pin_threads(None, gl=True)
SIGMAS = (0.0, 0.1, 0.2, 0.3, 0.5)
HOLD_STEPS = 45  # 1.5 s after the recorded actions


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="a dataset recorded by `omega0 sim collect` (one task)")
    ap.add_argument("--episodes", type=int, default=8, help="episodes replayed per sigma")
    ap.add_argument("--seed", type=int, required=True, help="the collection's --seed (episode i: seed S+i)")
    ap.add_argument("--controller", default=None, help="the motion codec the dataset was recorded with (default: "
                                                       "shipped)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from omega0.data import NormStats, OmegaDataset
    from omega0.eval.rollout import run_replay
    from omega0.sim.collect import load_codec, make_env

    ds = OmegaDataset(args.dataset, views=(), load_future=False)
    norm = NormStats.from_dataset(args.dataset)
    episodes = [ds.read_episode(e, keys=["action"]) for e in range(ds.meta.num_episodes)]
    z = [norm.normalize_action(np.asarray(ep["action"], np.float64))[:, :64] for ep in episodes]
    d1 = np.concatenate([np.diff(x, axis=0) for x in z])
    d2 = np.concatenate([np.diff(x, n=2, axis=0) for x in z])
    lag8 = np.concatenate([x[8:] - x[:-8] for x in z])
    report = {"dataset": args.dataset, "first_diff_rms": float(np.sqrt((d1**2).mean())),
              "second_diff_rms": float(np.sqrt((d2**2).mean())), "lag8_mse": float((lag8**2).mean()),
              "max_abs": float(max(np.abs(x).max() for x in z)), "replay_success": {}}

    seeds = [args.seed + e for e in range(len(episodes))]
    task = _task_name(args.dataset)
    report["task"] = task
    n = min(args.episodes, len(episodes))
    report["episodes"] = n
    env = make_env(task, codec=load_codec(args.controller), render=False)
    rng = np.random.default_rng(0)
    try:
        for sigma in SIGMAS:
            ok = 0
            for e in range(n):
                a = np.asarray(episodes[e]["action"], np.float64)
                zn = norm.normalize_action(a)
                zn[:, :64] += sigma * rng.standard_normal(zn[:, :64].shape)
                # Hold the last action for HOLD_STEPS more steps: the recording stops on the frame
                # its last stage latched, and a perturbed replay may latch it a few frames later.
                zn = np.concatenate([zn, np.repeat(zn[-1:], HOLD_STEPS, axis=0)])
                stages, _ = run_replay(env, seeds[e], norm.unnormalize_action(zn).astype(np.float32), env.max_steps,
                                       None)
                ok += bool(all(stages))
            if sigma == 0 and ok < n:
                raise SystemExit(f"latent.py: {n - ok} noise-free replays failed: are episode seeds {args.seed}+i?")
            report["replay_success"][str(sigma)] = ok / n
            print(f"replay with latent noise sigma {sigma:.1f}: {ok}/{n}", flush=True)
    finally:
        env.close()
    print(f"\nlatent (normalized): first-difference RMS {report['first_diff_rms']:.3f}, second-difference RMS "
          f"{report['second_diff_rms']:.3f}, lag-8 MSE {report['lag8_mse']:.3f}, max |z| {report['max_abs']:.1f}")
    if args.json:
        print(json.dumps(report))
    return 0


def _task_name(root: str) -> str:
    from omega0.sim.tasks import TASKS

    name = os.path.basename(os.path.normpath(root))
    if name in TASKS:
        return name
    raise SystemExit(f"latent.py: cannot tell the task of {root}; name the dataset folder after its task")


if __name__ == "__main__":
    sys.exit(main())
