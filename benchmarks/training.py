"""Stage-3 training throughput of the `sim` config: cached frozen features vs encoders online.

A synthetic ω-HOME dataset (omega0.data.synth, ego view, --size px) is written to a temporary
directory and its caches are built (timed). Then the same Stage-3 training step (AdamW on the
trained parts, training-time RTC, λ_video L_video) runs for --steps steps at --batch, first
with every frozen feature read from the caches (no video decoded, no encoder run), then with
the frozen encoders (V-JEPA, T5, Wan, VLM prefix) run online on decoded frames. samples/s
counts data loading + forward + backward + optimizer step. Peak memory is the process's peak
RSS (resource.getrusage) after each phase; it only grows, so the online figure includes the
cached phase. Ratios are measured in this one run; on 2 shared cores absolute numbers move
with the machine's load.

Fast step against the reference: the trainer's own step (`Trainer._train_step`: forward,
backward, grad clip, AdamW, lr schedule, EMA) on cached features, timed with fast_step=true
(the default) and fast_step=false (the first-written step) in this one run, interleaved in
rounds so that the machine's load hits both alike: `steps_per_s`, `steps_per_s_reference`.
The FLOPs of one step (torch.utils.flop_counter: matmuls and attention, forward + backward)
over its time give the achieved GFLOP/s, against this machine's matmul rate measured here
(a 1024^3 float32 matmul at the same thread count). --profile adds where a step's time goes:
data loading, predictor, condition fusion, DiT, the losses (video loss, noising) and the
rest of the forward, backward, optimizer (clip + AdamW + schedule + EMA); and by op class.

    python benchmarks/training.py [--json] [--batch 32] [--steps 3] [--episodes 3] [--frames 40]
                                  [--fast-steps 8] [--rounds 3] [--profile] [--no-online] [--compile]

--compile adds compile=true (torch.compile of the predictor, fusion and DiT for the step) to the
alternating rounds, `steps_per_s_compiled`, with its compile + warm-up time `compile_s`.
"""

from __future__ import annotations

from omega0.threads import pin_threads

pin_threads(2)

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402


def peak_rss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return r / 1024.0


def measure(cfg, steps: int) -> tuple[float, float]:
    """(samples/s over `steps` timed steps after one warm-up step, seconds per step)."""
    from torch.utils.data import DataLoader

    from omega0.training.model_prep import freeze
    from omega0.training.optim import build_optimizer
    from omega0.training.recipes import make_recipe
    from omega0.training.sampler import MixtureSampler

    recipe = make_recipe(cfg)
    policy = recipe.build_model()
    names = freeze(policy, recipe.frozen)
    params = dict(policy.named_parameters())
    opt = build_optimizer([(n, params[n]) for n in names], cfg)
    loader = DataLoader(recipe.train_dataset, batch_size=cfg.batch_size, sampler=MixtureSampler(recipe.sizes, seed=0),
                        collate_fn=recipe.collate, num_workers=0)
    it = iter(loader)

    def step() -> None:
        loss, _ = policy.compute_loss(next(it))
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    dt = time.perf_counter() - t0
    return steps * cfg.batch_size / dt, dt / steps


def matmul_gflops(threads: int, n: int = 1024, reps: int = 20) -> float:
    """This machine's float32 matmul rate now (best of `reps`), GFLOP/s."""
    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def make_trainer(cfg, out: Path):
    from omega0.training.recipes import make_recipe
    from omega0.training.trainer import Trainer

    trainer = Trainer(cfg, make_recipe(cfg), out)
    trainer._setup(None)
    return trainer, iter(trainer.loader)


def step_flops(trainer, it) -> float:
    """FLOPs (matmuls + attention, forward + backward) of one trainer step."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        trainer._train_step(next(it))
    return float(fc.get_total_flops())


def fast_vs_reference(fast_cfg, ref_cfg, steps: int, rounds: int, out: Path, compiled_cfg=None) -> dict:
    """steps/s of the trainer's step, fast and reference (and compiled), timed in alternating
    rounds (best round); the compiled trainer's first two steps (the compile) are timed apart."""
    runs = {"fast": make_trainer(fast_cfg, out / "fast"), "reference": make_trainer(ref_cfg, out / "ref")}
    if compiled_cfg is not None:
        runs["compiled"] = make_trainer(compiled_cfg, out / "compiled")
    flops, compile_s = {}, None
    for name, (tr, it) in runs.items():
        t0 = time.perf_counter()
        for _ in range(2):  # warm-up
            tr._train_step(next(it))
        if name == "compiled":
            compile_s = time.perf_counter() - t0
            flops[name] = float("nan")
            continue
        flops[name] = step_flops(tr, it)
    best = {name: float("inf") for name in runs}
    for _ in range(rounds):
        for name, (tr, it) in runs.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                tr._train_step(next(it))
            best[name] = min(best[name], (time.perf_counter() - t0) / steps)
    for tr, _ in runs.values():
        tr.close()
    return {"s_per_step": best, "flops": flops, "compile_s": compile_s}


def profile_step(cfg, steps: int, out: Path) -> tuple[dict, dict]:
    """Mean ms per step by phase (forward split by module hooks) and by op class (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    trainer, it = make_trainer(cfg, out)
    model = trainer.model
    acc: dict[str, float] = {}
    starts: dict[str, float] = {}

    def hook(name):
        def pre(mod, args):
            starts[name] = time.perf_counter()

        def post(mod, args, res):
            acc[name] = acc.get(name, 0.0) + time.perf_counter() - starts[name]
        return pre, post

    handles = []
    for name, mod in (("predictor", model.predictor), ("fusion", model.fusion), ("dit", model.dit),
                      ("fusion", model.state_encoder)):
        if mod is None:
            continue
        pre, post = hook(name)
        handles += [mod.register_forward_pre_hook(pre), mod.register_forward_hook(post)]

    def timed_step():
        from omega0.training.model_prep import to_device

        t0 = time.perf_counter()
        batch = to_device(next(it), trainer.env.device)
        t1 = time.perf_counter()
        loss, _ = trainer.wrapped(batch)
        t2 = time.perf_counter()
        loss.backward()
        t3 = time.perf_counter()
        params = [p for _, p in trainer.trained]
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        trainer.optimizer.step()
        trainer.scheduler.step()
        trainer.optimizer.zero_grad(set_to_none=True)
        trainer.ema.update(trainer.trained)
        t4 = time.perf_counter()
        return {"data": t1 - t0, "forward": t2 - t1, "backward": t3 - t2, "optimizer": t4 - t3}

    for _ in range(2):
        timed_step()
    acc.clear()
    phases: dict[str, float] = {}
    for _ in range(steps):
        for k, v in timed_step().items():
            phases[k] = phases.get(k, 0.0) + v
    fwd = phases.pop("forward")
    mods = {k: acc.get(k, 0.0) for k in ("predictor", "fusion", "dit")}
    table = {"data loading": phases["data"], "predictor (fwd)": mods["predictor"],
             "fusion + state (fwd)": mods["fusion"], "DiT (fwd)": mods["dit"],
             "losses, noise, video loss (fwd)": fwd - sum(mods.values()), "backward": phases["backward"],
             "optimizer (clip, AdamW, lr, EMA)": phases["optimizer"]}
    table = {k: 1e3 * v / steps for k, v in table.items()}
    for h in handles:
        h.remove()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(steps):
            timed_step()
    trainer.close()
    return table, _op_classes(prof, steps)


def _op_classes(prof, steps: int) -> dict[str, float]:
    """ms per step of aten ops by class: matmul, attention, the rest (torch.profiler self CPU time).
    (The fast step's attention runs as matmuls + softmax on CPU: its bmm count as matmul here.)"""
    classes = {"matmul (mm/addmm/bmm)": 0.0, "attention (sdpa fwd+bwd)": 0.0, "elementwise, norms, copies": 0.0}
    for ev in prof.key_averages():
        if not ev.key.startswith("aten::"):
            continue
        us = ev.self_cpu_time_total
        if ev.key in ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm"):
            classes["matmul (mm/addmm/bmm)"] += us
        elif "scaled_dot_product" in ev.key:
            classes["attention (sdpa fwd+bwd)"] += us
        else:
            classes["elementwise, norms, copies"] += us
    return {k: v / 1e3 / steps for k, v in classes.items()}


def main() -> int:  # noqa: PLR0915 (a benchmark: set up, measure, print one flat report)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--batch", type=int, default=32, help="the sim config's batch")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per setting (after one warm-up)")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--fast-steps", type=int, default=8, help="timed trainer steps per round, fast vs reference")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds (the best round counts)")
    ap.add_argument("--profile", action="store_true", help="print where a step's time goes")
    ap.add_argument("--no-online", action="store_true", help="skip the encoders-online setting")
    ap.add_argument("--compile", action="store_true", help="also time compile=true (torch.compile; ~45 s cold)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)

    from omega0.data import NormStats
    from omega0.data.keys import IMAGE_EGO
    from omega0.data.synth import write_synthetic
    from omega0.training.cache import ENCODERS, FINGERPRINT_NAME, build_cache, policy_cache_spec
    from omega0.training.config import resolve_config
    from omega0.training.recipes import build_policy

    with tempfile.TemporaryDirectory() as tmp:
        root = write_synthetic(Path(tmp) / "ds", episodes=args.episodes, frames=args.frames,
                               image_size=(args.size, args.size), views=(IMAGE_EGO,), seed=0)
        base = [f"datasets={root}", f"batch_size={args.batch}", "val_episodes=0", "tensorboard=false"]
        cached_cfg = resolve_config("sim", "stage3", base + ["use_cache=true"])
        online_cfg = resolve_config("sim", "stage3", base + ["use_cache=false"])
        policy = build_policy(cached_cfg, NormStats.from_dataset(root))
        fps = policy.encoder_fingerprints()
        t0 = time.perf_counter()
        for enc in ENCODERS:
            if FINGERPRINT_NAME[enc] in fps:
                build_cache(root, policy_cache_spec(policy, enc, (IMAGE_EGO,)), batch_size=16, progress=False)
        build_s = time.perf_counter() - t0
        from omega0.data import DatasetMeta

        frames = DatasetMeta.load(root).num_frames
        del policy
        import dataclasses

        gflops_peak = matmul_gflops(args.threads)
        torch.set_num_threads(args.threads)
        fast_cfg = dataclasses.replace(cached_cfg, fast_step=True, ema=True)
        ref_cfg = dataclasses.replace(cached_cfg, fast_step=False, ema=True)
        comp_cfg = dataclasses.replace(fast_cfg, compile=True) if args.compile else None
        fr = fast_vs_reference(fast_cfg, ref_cfg, args.fast_steps, args.rounds, Path(tmp) / "runs", comp_cfg)
        breakdown = classes = None
        if args.profile:
            breakdown, classes = profile_step(fast_cfg, args.fast_steps, Path(tmp) / "prof")
            ref_breakdown, ref_classes = profile_step(ref_cfg, args.fast_steps, Path(tmp) / "prof_ref")
        cached_sps, cached_step = measure(cached_cfg, args.steps)
        cached_rss = peak_rss_mb()
        if args.no_online:
            online_sps, online_step, online_rss = float("nan"), float("nan"), float("nan")
        else:
            online_sps, online_step = measure(online_cfg, args.steps)
            online_rss = peak_rss_mb()

    sps = 1.0 / fr["s_per_step"]["fast"]
    sps_ref = 1.0 / fr["s_per_step"]["reference"]
    gf = fr["flops"]["fast"] * sps / 1e9
    gf_ref = fr["flops"]["reference"] * sps_ref / 1e9
    print(f"Trainer step (cached features, batch {args.batch}, {args.threads} threads; best of {args.rounds} "
          f"alternating rounds of {args.fast_steps} steps)")
    print(f"{'step':<28}{'steps/s':>10}{'s/step':>10}{'GFLOP/step':>12}{'GFLOP/s':>10}{'of matmul':>11}")
    for name, s_, f_, g_ in (("fast (fast_step=true)", sps, fr["flops"]["fast"], gf),
                             ("reference (fast_step=false)", sps_ref, fr["flops"]["reference"], gf_ref)):
        print(f"{name:<28}{s_:>10.2f}{1 / s_:>10.3f}{f_ / 1e9:>12.2f}{g_:>10.1f}{g_ / gflops_peak:>10.0%}")
    print(f"fast / reference: {sps / sps_ref:.2f}x (goal >= 2x); matmul rate here {gflops_peak:.1f} GFLOP/s")
    sps_comp = None
    if args.compile:
        sps_comp = 1.0 / fr["s_per_step"]["compiled"]
        print(f"compiled (compile=true)       {sps_comp:>8.2f}{1 / sps_comp:>10.3f}   -> {sps_comp / sps_ref:.2f}x the "
              f"reference, {sps_comp / sps:.2f}x the fast step, after {fr['compile_s']:.0f} s of compile + warm-up")
    if breakdown is not None:
        print("where a step's time goes (ms/step; forward split by module hooks):")
        print(f"{'phase':<36}{'fast':>10}{'reference':>11}")
        for k in breakdown:
            print(f"{k:<36}{breakdown[k]:>10.1f}{ref_breakdown[k]:>11.1f}")
        print(f"{'total':<36}{sum(breakdown.values()):>10.1f}{sum(ref_breakdown.values()):>11.1f}")
        print("by op class (torch.profiler self CPU time, ms/step; the fast step's attention is bmm + softmax, "
              "counted as matmul and elementwise):")
        for k in classes:
            print(f"{k:<36}{classes[k]:>10.1f}{ref_classes[k]:>11.1f}")
    ratio = cached_sps / online_sps
    print(f"Stage-3 training, `sim` config, batch {args.batch}, {args.threads} threads, "
          f"{args.size}x{args.size} ego frames ({frames} frames, caches built in {build_s:.1f} s = "
          f"{frames / build_s:.1f} frames/s)")
    print(f"{'setting':<28}{'samples/s':>12}{'s/step':>10}{'peak RSS MB':>14}")
    print(f"{'cached features':<28}{cached_sps:>12.2f}{cached_step:>10.3f}{cached_rss:>14.0f}")
    print(f"{'frozen encoders online':<28}{online_sps:>12.2f}{online_step:>10.3f}{online_rss:>14.0f}")
    print(f"cache speed-up: {ratio:.1f}x (goal >= 5x) -> {'met' if ratio >= 5 else 'NOT met'}")
    if args.json:
        print(json.dumps({
            "cached_samples_per_s": round(cached_sps, 3), "online_samples_per_s": round(online_sps, 3),
            "speedup": round(ratio, 2), "cached_s_per_step": round(cached_step, 4),
            "online_s_per_step": round(online_step, 4), "cache_build_s": round(build_s, 2),
            "cache_build_frames": frames, "peak_rss_mb_cached": round(cached_rss, 1),
            "peak_rss_mb_online": round(online_rss, 1), "batch": args.batch, "threads": args.threads,
            "steps_per_s": round(sps, 3), "steps_per_s_reference": round(sps_ref, 3),
            "fast_speedup": round(sps / sps_ref, 3), "gflop_per_step": round(fr["flops"]["fast"] / 1e9, 3),
            "gflop_per_step_reference": round(fr["flops"]["reference"] / 1e9, 3),
            "achieved_gflops": round(gf, 2), "achieved_gflops_reference": round(gf_ref, 2),
            "matmul_gflops": round(gflops_peak, 2), "fraction_of_matmul": round(gf / gflops_peak, 3),
            **({"steps_per_s_compiled": round(sps_comp, 3), "compile_s": round(fr["compile_s"], 1)}
               if sps_comp else {}),
            **({"breakdown_ms": {k: round(v, 2) for k, v in breakdown.items()},
                "breakdown_ms_reference": {k: round(v, 2) for k, v in ref_breakdown.items()},
                "op_class_ms": {k: round(v, 2) for k, v in classes.items()},
                "op_class_ms_reference": {k: round(v, 2) for k, v in ref_classes.items()}} if breakdown else {}),
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
