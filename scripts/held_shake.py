"""How much a held object shakes: the clean_bed expert's dustpan, raw tracking against the latent controller.

Runs the expert of a task on one seed three times: with the World tracking the expert's reference
itself (no codec), through a motion codec with the encoder's latent, and through it with the
decoder inverted (MotionCodec.invert_numpy, what clean_bed's expert records). Over the steps
where the held body is carried (from the first step the task's `carried_stage` latches to the
episode's end) it prints the body's angular and linear speed (median, 95th percentile), the
pelvis height's change per control step (RMS of the first and second differences) and the joints'
error after each step against the reference frame the step was to reach (mean over the 29 joints;
median, 95th percentile).

    python scripts/held_shake.py --seed 113 [--controller DIR] [--task clean_bed --body dustpan]
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np
import torch


def measure(task: str, body: str, seed: int, codec, raw: bool, carried_stage: int, latent_source: str) -> dict:
    from omega0.sim.collect import make_env
    from omega0.sim.episode import ExpertDriver, run_episode

    env = make_env(task, codec=codec, render=False)
    try:
        ang, lin, height, carried, joint_err = [], [], [], [], []
        ids: dict[str, int] = {}

        driver = ExpertDriver(env, seed, codec, raw=raw, latent_source=latent_source)

        def after(obs) -> None:  # the World exists once the episode has reset
            if not ids:
                ids[body] = mujoco.mj_name2id(env.world.model, mujoco.mjtObj.mjOBJ_BODY, body)
                if ids[body] < 0:
                    raise SystemExit(f"held_shake: task {task!r} has no body {body!r}")
            vel = env.world.data.cvel[ids[body]]  # (angular, linear), world-aligned
            ang.append(float(np.linalg.norm(vel[:3])))
            lin.append(float(np.linalg.norm(vel[3:])))
            height.append(float(env.world.base_pose()[3]))
            carried.append(bool(env.info()["stages"][carried_stage]))
            asked = driver.decided[-1].window[0][:29]  # the reference frame this step was to reach
            joint_err.append(float(np.abs(env.world.joint_positions() - asked).mean()))

        run = run_episode(env, seed, driver, after_step=after)
    finally:
        env.close()
    if not any(carried):
        how = "raw" if raw else f"codec, {latent_source}"
        raise SystemExit(f"held_shake: stage {carried_stage} never latched on seed {seed} ({how})")
    first = carried.index(True)
    a, v, h, j = (np.asarray(x[first:]) for x in (ang, lin, height, joint_err))
    return {"steps": len(a), "success": all(run.stages), "ang_p50": np.median(a), "ang_p95": np.percentile(a, 95),
            "lin_p50": np.median(v), "lin_p95": np.percentile(v, 95),
            "dz_rms_mm": 1000 * np.sqrt(np.mean(np.diff(h) ** 2)),
            "d2z_rms_mm": 1000 * np.sqrt(np.mean(np.diff(h, 2) ** 2)), "joint_p50": np.median(j),
            "joint_p95": np.percentile(j, 95)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="clean_bed")
    ap.add_argument("--body", default="dustpan", help="the held body")
    ap.add_argument("--carried-stage", type=int, default=1,
                    help="index of the stage from whose latching on the body counts as carried (clean_bed: the "
                         "balls in the dustpan)")
    ap.add_argument("--seed", type=int, default=113)
    ap.add_argument("--controller", default=None, help="motion codec checkpoint dir (default: shipped)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    from omega0.sim.controller import MotionCodec

    codec = MotionCodec.load(args.controller) if args.controller else MotionCodec.load_default()
    print(f"{args.task} seed {args.seed}, {args.body} from stage {args.carried_stage} on")
    print("tracking          steps  success  ang. speed p50 / p95 (rad/s)  lin. speed p50 / p95 (m/s)  "
          "pelvis dz / d2z RMS (mm)  joint error p50 / p95 (rad)")
    for name, raw, source in (("raw", True, "encode"), ("codec, encoder", False, "encode"),
                              ("codec, inverted", False, "invert")):
        r = measure(args.task, args.body, args.seed, codec, raw, args.carried_stage, source)
        print(f"{name:16s} {r['steps']:6d}  {str(r['success']):7s}  {r['ang_p50']:13.3f} / {r['ang_p95']:.3f}"
              f"  {r['lin_p50']:17.3f} / {r['lin_p95']:.3f}  {r['dz_rms_mm']:13.3f} / {r['d2z_rms_mm']:.3f}"
              f"  {r['joint_p50']:16.4f} / {r['joint_p95']:.4f}")


if __name__ == "__main__":
    main()
