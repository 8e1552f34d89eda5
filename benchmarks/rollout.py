"""Closed-loop rollout speed: control steps/s of the shipped policy in the household, with every
view rendered at every step (eager) against images rendered only when the policy reads them (lazy,
what `omega0 eval rollout` runs), in one run, on the same trial.

    MUJOCO_GL=egl python benchmarks/rollout.py [--json] [--task pick_and_place] [--steps 240] [--repeats 2]

One trial = `--steps` control steps of `omega0.eval.rollout.checkpoint_driver` (the runtime's
receding-horizon executor, H=25, K=8, simulated delay 0) on seed 7000, one thread. The policy reads
one view every K steps, so the lazy env renders one pass in K where the eager one renders two every
step. The actions of the two runs must be identical (`actions_equal`): lazy images change when
pixels are rendered, never which.
"""

from __future__ import annotations

from omega0.threads import pin_threads

pin_threads(1, gl=True)

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402


def one_trial(policy, codec, task: str, steps: int, lazy: bool) -> tuple[float, np.ndarray]:
    """(seconds, actions (T, 66)) of one trial."""
    from omega0.eval.rollout import checkpoint_driver
    from omega0.sim.collect import make_env
    from omega0.sim.episode import run_episode

    env = make_env(task, codec=codec, max_steps=steps, lazy_images=lazy)
    act, close = checkpoint_driver(policy, 7000)
    actions = []

    def record(obs):
        a = act(obs)
        actions.append(np.array(a))
        return a

    try:
        t0 = time.perf_counter()
        run_episode(env, 7000, record, steps)
        return time.perf_counter() - t0, np.stack(actions)
    finally:
        close()
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--task", default="pick_and_place")
    ap.add_argument("--steps", type=int, default=240)
    ap.add_argument("--repeats", type=int, default=2, help="trials per mode (the fastest counts)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    import logging

    logging.getLogger("omega0").setLevel(logging.ERROR)  # the guard's per-step clipping notes
    from omega0.eval.rollout import load_checkpoint_policy
    from omega0.sim.assets import shipped_policy_dir
    from omega0.sim.collect import load_codec

    policy, codec = load_checkpoint_policy(str(shipped_policy_dir())), load_codec(None)
    best, actions = {}, {}
    for _ in range(args.repeats):
        for lazy in (False, True):  # interleaved, so that both modes see the same load
            s, a = one_trial(policy, codec, args.task, args.steps, lazy)
            best[lazy] = min(best.get(lazy, float("inf")), s)
            actions.setdefault(lazy, a)
    eager, lazy = args.steps / best[False], args.steps / best[True]
    equal = bool(np.array_equal(actions[False], actions[True]))
    print(f"{args.task}, {args.steps} control steps, shipped policy, 1 thread (fastest of {args.repeats})")
    print(f"{'images':<34} {'steps/s':>8} {'ms/step':>8}")
    print(f"{'eager (all views, every step)':<34} {eager:8.1f} {1e3 / eager:8.2f}")
    print(f"{'lazy (the policy view, when read)':<34} {lazy:8.1f} {1e3 / lazy:8.2f}")
    print(f"speedup {lazy / eager:.2f}x; actions identical: {equal}")
    if args.json:
        print(json.dumps({"rollout_steps_per_s_eager": eager, "rollout_steps_per_s": lazy,
                          "speedup": lazy / eager, "actions_equal": equal}))


if __name__ == "__main__":
    main()
