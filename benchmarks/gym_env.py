"""Gymnasium env speed: env steps/s of omega0/<Task>-v0 in one process and vectorized over 1 and 2.

Each step is a full benchmark step: the latent decoder, the kinematic whole-body execution with
object physics, the stage checks and the three 96 x 96 views (ego RGB, exo RGB, exo depth).
Random actions from the action space (seeded); episodes reset automatically.
  - steps_per_s_inprocess: one env, `gymnasium.make`, in this process.
  - steps_per_s_1: `gymnasium.vector.AsyncVectorEnv` of 1 env (1 worker process).
  - steps_per_s_2: `AsyncVectorEnv` of 2 envs (2 worker processes): env steps/s summed over both.
The 2-process number scales with free cores: on a 2-core machine that is also training, expect
well under twice the 1-process number.

    MUJOCO_GL=egl python benchmarks/gym_env.py [--json] [--steps 150] [--task pick_and_place]
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

pin_threads(1, gl=True)

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

import omega0.sim.gym as og  # noqa: E402


def _actions(space, n: int, seed: int) -> np.ndarray:
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def bench_inprocess(task: str, steps: int) -> float:
    env = gymnasium.make(og.env_id(task))
    try:
        actions = _actions(env.action_space, steps, 0)
        env.reset(seed=0)
        env.step(actions[0])  # the first step loads the controller and the renderer
        t0 = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - t0)
    finally:
        env.close()


def bench_vector(task: str, steps: int, num_envs: int) -> float:
    envs = gymnasium.vector.AsyncVectorEnv([og.make_env_fn(task)] * num_envs, context="spawn")
    try:
        actions = _actions(envs.action_space, steps, 0)
        envs.reset(seed=list(range(num_envs)))
        envs.step(actions[0])
        t0 = time.perf_counter()
        for a in actions:
            envs.step(a)  # autoreset (next step) at episode ends
        return num_envs * steps / (time.perf_counter() - t0)
    finally:
        envs.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--steps", type=int, default=150, help="timed steps per env (default 150)")
    ap.add_argument("--task", default="pick_and_place")
    args = ap.parse_args()
    if args.steps < 1:
        ap.error("--steps must be >= 1")
    res = {
        "task": args.task,
        "steps": args.steps,
        "cpus": os.cpu_count(),
        "steps_per_s_inprocess": round(bench_inprocess(args.task, args.steps), 1),
        "steps_per_s_1": round(bench_vector(args.task, args.steps, 1), 1),
        "steps_per_s_2": round(bench_vector(args.task, args.steps, 2), 1),
    }
    res["speedup_2_over_1"] = round(res["steps_per_s_2"] / res["steps_per_s_1"], 2)
    print(f"{og.env_id(args.task)}: in-process {res['steps_per_s_inprocess']} steps/s; AsyncVectorEnv 1 process "
          f"{res['steps_per_s_1']} steps/s, 2 processes {res['steps_per_s_2']} steps/s "
          f"(x{res['speedup_2_over_1']}; {res['cpus']} CPUs)")
    if args.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
