"""Where a pick_and_place policy misses the apple: its stance, or its reach?

    .venv/bin/python experiments/grasp_reach.py [--checkpoint DIR] [--seed 7000] [--trials 4] [--json]

For each seed, the expert (through the shipped codec) and the policy (default: the shipped
checkpoint; `omega0 eval rollout`'s executor, simulated delay 0) run the same layout. At the first
step a hand's command crosses 0.5 (the grasp trigger), it reports, in the robot's base frame:

  - stance: where the apple lies relative to the pelvis (x forward, y left), and the policy's
    stance error = its apple position minus the expert's on the same seed (the expert stands
    where its grasp works, ±14 cm sideways of the grasping hand);
  - reach: the closing palm's offset from the apple, and its error against the expert's offset.

A policy whose reach error matches its stance error replays a stance-relative arm motion from the
wrong spot (it does not servo the arm to the apple); a small stance error with a large reach error
points at the arm. A policy that never closes a hand gets no row (closes: false).

JSON keys (last line): trials, closes, stance_error_m (mean |error|), reach_error_m, per_seed.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from omega0.threads import pin_threads

pin_threads(None, gl=True)


def _base_frame(world, point: np.ndarray) -> np.ndarray:
    x, y, yaw, _ = world.base_pose()
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(point, dtype=np.float64) - np.array([x, y, 0.0])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])


def first_close(env, seed: int, act) -> dict | None:
    """Run `act` on `seed` until a hand command first crosses 0.5; the apple and palm in the base frame then."""
    from omega0.sim.episode import run_episode

    seen: dict = {}
    prev = np.zeros(2)

    def watch(obs):
        nonlocal prev
        if seen:
            return None
        action = act(obs)
        if action is None:
            return None
        hand = np.asarray(action, dtype=np.float64)[-2:]
        closing = np.flatnonzero((hand > 0.5) & (prev <= 0.5))
        prev = hand
        if closing.size:
            w, side = env.world, int(closing[0])
            apple = w.body_pos("apple")
            palm = w.data.site_xpos[w.idx.palm_sites[side]].copy()
            seen.update(step=env.steps, side=side, apple=_base_frame(w, apple),
                        reach=_base_frame(w, palm) - _base_frame(w, apple))
        return action

    run_episode(env, seed, watch, env.max_steps)
    return seen or None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="policy checkpoint (default: the shipped one)")
    ap.add_argument("--seed", type=int, default=7000)
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--noise-scale", type=float, default=None,
                    help="the executor's sampling temperature (default: the checkpoint's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import torch

    from omega0.eval.rollout import checkpoint_driver, load_checkpoint_policy, shipped_checkpoint
    from omega0.sim.collect import load_codec, make_env
    from omega0.sim.episode import ExpertDriver

    torch.set_num_threads(1)
    codec = load_codec(None)
    policy = load_checkpoint_policy(args.checkpoint or str(shipped_checkpoint()))
    env = make_env("pick_and_place", codec=codec, render=True)
    rows = []
    try:
        for i in range(args.trials):
            seed = args.seed + i
            expert = first_close(env, seed, ExpertDriver(env, seed, codec))
            act, close = checkpoint_driver(policy, seed, noise_scale=args.noise_scale)
            try:
                pol = first_close(env, seed, act)
            finally:
                close()
            row = {"seed": seed, "closes": pol is not None}
            if expert is not None:
                row.update(expert_step=expert["step"], expert_apple=expert["apple"].round(3).tolist(),
                           expert_reach=expert["reach"].round(3).tolist())
            if pol is not None and expert is not None:
                row.update(policy_step=pol["step"], policy_apple=pol["apple"].round(3).tolist(),
                           policy_reach=pol["reach"].round(3).tolist(), same_hand=pol["side"] == expert["side"],
                           stance_error_m=round(float(np.linalg.norm((pol["apple"] - expert["apple"])[:2])), 3),
                           reach_error_m=round(float(np.linalg.norm(pol["reach"] - expert["reach"])), 3))
            rows.append(row)
    finally:
        env.close()
    print(f"{'seed':>6} {'closes':>6} {'same hand':>9} {'expert apple (x, y)':>20} {'policy apple (x, y)':>20} "
          f"{'stance err m':>12} {'reach err m':>11}")
    for r in rows:
        ea = r.get("expert_apple", [float("nan")] * 2)
        pa = r.get("policy_apple", [float("nan")] * 2)
        print(f"{r['seed']:>6} {str(r['closes']):>6} {str(r.get('same_hand', '-')):>9} "
              f"{f'({ea[0]:.3f}, {ea[1]:.3f})':>20} {f'({pa[0]:.3f}, {pa[1]:.3f})':>20} "
              f"{r.get('stance_error_m', float('nan')):>12.3f} {r.get('reach_error_m', float('nan')):>11.3f}")
    measured = [r for r in rows if "stance_error_m" in r]
    out = {"trials": len(rows), "closes": sum(r["closes"] for r in rows),
           "stance_error_m": round(float(np.mean([r["stance_error_m"] for r in measured])), 3) if measured else None,
           "reach_error_m": round(float(np.mean([r["reach_error_m"] for r in measured])), 3) if measured else None,
           "per_seed": rows}
    print(f"mean stance error {out['stance_error_m']} m, mean reach error {out['reach_error_m']} m "
          f"({len(measured)} of {len(rows)} trials closed a hand)")
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
