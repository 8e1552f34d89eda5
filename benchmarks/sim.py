"""Household simulator speed: physics + control steps/s, render ms per step, s per recorded episode.

Scene: a representative room (table, basket, apple, towel, drawer, fridge, shelf, stain) with the
G1 walking and moving both arms (a sinusoidal whole-body target), so objects, contacts and a moving
robot are all in the measurement. One thread.
  - steps_per_s: 30 Hz control steps (kinematic robot + object physics substeps), no rendering.
    Goal >= 300/s.
  - render_ms: ego RGB + exo RGB + exo depth at 96 x 96 per step (after the first render, which
    creates the GL context: reported separately as renderer_init_s). Goal <= 25 ms.
  - episode_s: one recorded 300-step episode: reset, step, render the three views every step, and
    write it with omega0.data.DatasetWriter (video encoding included). Goal <= 10 s.
With --task NAME the episode is that task's expert recorded through the latent codec, exactly as
`omega0 sim collect` records (it may end before --steps when the expert finishes).

    MUJOCO_GL=egl python benchmarks/sim.py [--json] [--steps 300] [--task NAME]
"""

from __future__ import annotations

import os

from omega0.threads import pin_threads

pin_threads(1, gl=True)

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from omega0.data.keys import ACTION, STATE, VIEW_KEYS  # noqa: E402
from omega0.sim import robot as R  # noqa: E402
from omega0.sim import scene as S  # noqa: E402
from omega0.sim.types import WholeBodyTarget  # noqa: E402
from omega0.sim.world import World  # noqa: E402

GOALS = {"steps_per_s": 300.0, "render_ms": 25.0, "episode_s": 10.0}


def build_room() -> World:
    spec = S.new_scene()
    S.add_table(spec, "table", (0.9, 0.0))
    S.add_basket(spec, "basket", (0.6, -0.6))
    S.add_item(spec, "apple", "apple", (0.75, 0.15, 0.79))
    S.add_item(spec, "towel", "towel", (0.8, -0.15, 0.77))
    S.add_drawer(spec, "drawer", (0.0, 1.6), yaw=-np.pi / 2)
    S.add_appliance(spec, "fridge", "fridge", (-1.4, -0.6))
    S.add_shelf(spec, "shelf", (1.4, 1.5), yaw=np.pi / 2)
    S.add_stain(spec, "spot", (0.9, 0.1, 0.75))
    return World(spec)


def motion(k: int) -> WholeBodyTarget:
    """A smooth whole-body target: walk forward and turn, swing the arms, bob the legs."""
    j = R.STAND_JOINTS.copy()
    s = np.sin(2 * np.pi * k / 60.0)
    for side, sg in (("left", 1.0), ("right", -1.0)):
        j[R.BODY_JOINTS.index(f"{side}_shoulder_pitch_joint")] = -0.5 + 0.4 * sg * s
        j[R.BODY_JOINTS.index(f"{side}_hip_pitch_joint")] = -0.2 - 0.2 * sg * s
        j[R.BODY_JOINTS.index(f"{side}_knee_joint")] = 0.4 + 0.2 * sg * s
        j[R.BODY_JOINTS.index(f"{side}_ankle_pitch_joint")] = -0.2
    return WholeBodyTarget(j, np.array([0.3, 0.0]), 0.2 * s, 0.75, np.array([0.5 + 0.5 * s, 0.0]))


def bench_steps(world: World, n: int) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second of this process)."""
    world.reset()
    t, c = time.perf_counter(), time.process_time()
    for k in range(n):
        world.apply_target(motion(k))
    return n / (time.perf_counter() - t), n / max(time.process_time() - c, 1e-9)


def bench_render(world: World, n: int) -> tuple[float, float, float]:
    """(wall ms per 3-view render, CPU ms per render (all threads of this process), first-render s)."""
    world.reset()
    t = time.perf_counter()
    world.render()
    init = time.perf_counter() - t
    wall = cpu = 0.0
    for k in range(n):
        world.apply_target(motion(k))
        t, c = time.perf_counter(), time.process_time()
        world.render()
        wall += time.perf_counter() - t
        cpu += time.process_time() - c
    return 1000.0 * wall / n, 1000.0 * cpu / n, init


def bench_episode(n: int, task: str | None) -> tuple[float, dict]:
    """One recorded episode of ``n`` steps; with ``task``, the real collect pipeline (expert ->
    codec encoder -> latent -> decoder -> world, three views rendered, DatasetWriter)."""
    from omega0.data import DatasetWriter

    t0 = time.perf_counter()
    parts: dict[str, float] = {}
    if task:
        from omega0.sim.collect import episode_to_record, load_codec, make_env, run_expert_episode

        codec = load_codec()
        env = make_env(task, codec=codec, max_steps=n)
        parts["setup_s"] = time.perf_counter() - t0
        t = time.perf_counter()
        ep = run_expert_episode(env, seed=0, codec=codec, record_images=True, max_steps=n)
        parts["expert_episode_s"] = time.perf_counter() - t
        parts["expert_steps"] = float(ep.length)
        record = episode_to_record(ep)
        env.close()
    else:
        world = build_room()
        world.reset()
        obs = {**world.render(), STATE: world.robot_state()}
        parts["reset_s"] = time.perf_counter() - t0
        frames = {k: [obs[k]] for k in VIEW_KEYS}
        states = [obs[STATE]]
        t = time.perf_counter()
        for k in range(n - 1):
            world.apply_target(motion(k))
            obs = {**world.render(), STATE: world.robot_state()}
            for key in VIEW_KEYS:
                frames[key].append(obs[key])
            states.append(obs[STATE])
        parts["step_render_s"] = time.perf_counter() - t
        world.close()
        record = {key: np.stack(v) for key, v in frames.items()}
        record[STATE] = np.stack(states).astype(np.float32)
        record[ACTION] = np.zeros((n, 66), np.float32)
        record["task"] = "benchmark room"
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        with DatasetWriter.create(os.path.join(tmp, "ds"), has_smpl=False, robot_type="unitree_g1_dex3_sim") as w:
            w.add_episode(record)
    parts["write_s"] = time.perf_counter() - t
    return time.perf_counter() - t0, parts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--steps", type=int, default=300, help="control steps per measurement (default 300)")
    ap.add_argument("--task", default=None, help="a registered task for the episode measurement")
    args = ap.parse_args()
    if args.steps < 2:
        ap.error("--steps must be >= 2")
    world = build_room()
    load0 = os.getloadavg()[0]
    sps, sps_cpu = bench_steps(world, args.steps)
    render_ms, render_cpu_ms, init_s = bench_render(world, min(args.steps, 100))
    world.close()
    c0 = time.process_time()
    episode_s, parts = bench_episode(args.steps, args.task)
    episode_cpu_s = time.process_time() - c0
    res = {"steps_per_s": round(sps, 1), "render_ms": round(render_ms, 2), "episode_s": round(episode_s, 2),
           "steps_per_cpu_s": round(sps_cpu, 1), "render_cpu_ms": round(render_cpu_ms, 2),
           "episode_cpu_s": round(episode_cpu_s, 2), "loadavg_1min": round(load0, 2), "cpus": os.cpu_count(),
           "renderer_init_s": round(init_s, 3), "episode_steps": args.steps,
           **{f"episode_{k}": round(v, 2) for k, v in parts.items()},
           "goals": GOALS, "mujoco_gl": os.environ.get("MUJOCO_GL")}
    print(f"load average {load0:.2f} on {os.cpu_count()} CPUs (wall times suffer when the machine is shared; "
          "CPU times are this process's, all threads)")
    print(f"{'measure':<30}{'wall':>10}{'cpu':>10}  goal (wall)")
    print(f"{'physics+control steps/s':<30}{sps:>10.1f}{sps_cpu:>10.1f}  >= {GOALS['steps_per_s']:.0f}")
    print(f"{'render ms / step (3 views)':<30}{render_ms:>10.2f}{render_cpu_ms:>10.2f}  <= {GOALS['render_ms']:.0f}")
    print(f"{'renderer init s':<30}{init_s:>10.3f}")
    print(f"{'episode s (' + str(args.steps) + ' steps, recorded)':<30}{episode_s:>10.2f}{episode_cpu_s:>10.2f}"
          f"  <= {GOALS['episode_s']:.0f}")
    for k, v in parts.items():
        print(f"{'  ' + k:<30}{v:>10.2f}")
    if args.json:
        print(json.dumps(res))


if __name__ == "__main__":
    main()
