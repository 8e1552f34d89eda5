"""Policy-update latency of the `sim` preset on this CPU, and the `full` preset's cost.

    .venv/bin/python benchmarks/inference.py [--json] [--threads 2] [--iters 50]
    .venv/bin/python benchmarks/inference.py --full-device cuda   # on a GPU: full preset, bf16, random weights

One policy update = encoders once (V-JEPA current frame + VLM prefix; the T5 instruction
features come from the per-instruction cache), predictor + condition fusion once, the DiT
once per DDIM step. Reported: median ms over --iters calls after warm-up, split into those
three parts, for 5, 10 and 20 DDIM steps; the sim update's FLOPs and the time they take at this
CPU's measured matmul rate on the DiT's shapes (the floor of the update); the sim training step
(batch 32, cached features, forward + backward + AdamW); the full preset's FLOPs per update (meta device) and the time
they imply on an H100 at 40% of its 989 TFLOPS dense bf16 peak, beside the paper's 0.14 s.
The sim encoders are random-init small configs (no pretrained weights here): their timing
is that of the architecture, not of the pretrained checkpoints.

Backends: the same update exported (omega0 export onnx, 10 DDIM steps) and run by ONNX Runtime
against PyTorch, timed alternately in this run: `update_ms_onnx`, `update_ms_torch`, each
against the FLOP floor (`update_ms_flop_bound`, the lower of two measurements of the rate).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from functools import partial

import numpy as np
import torch


def _median_ms(fn, iters: int, warmup: int = 5, cpu: list | None = None, best: list | None = None) -> float:
    """Median wall-clock ms; appends the mean process CPU ms per call (all threads) to ``cpu`` and
    the fastest call (the least-preempted one on a shared machine) to ``best``."""
    for _ in range(warmup):
        fn()
    ts = []
    c0 = time.process_time()
    for _ in range(iters):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1e3)
    if cpu is not None:
        cpu.append((time.process_time() - c0) / iters * 1e3)
    if best is not None:
        best.append(min(ts))
    return statistics.median(ts)


def _norm_stats(emb):
    from omega0.data.normalize import NormStats

    rng = np.random.default_rng(0)
    return NormStats.from_arrays(rng.normal(size=(100, emb.state_dim)).astype(np.float32),
                                 rng.normal(size=(100, emb.action_dim)).astype(np.float32), emb.name)


def _dit_loop(policy, c, m, p, noise, steps):
    """The DiT's share of an update: the condition prepared for the sampler's timesteps, then the DDIM loop."""
    prepared = policy.dit.prepare(c, m, p, timesteps=policy.schedule.ddim_timesteps(steps))
    return policy.schedule.ddim_sample(lambda z, t, clean: policy.dit(z, t, clean, prepared=prepared), noise,
                                       steps=steps)


def _reference_update(policy, obs, noise, steps):
    """The policy update as first written: the adaLN modulation recomputed at every DDIM step and
    the float64 DDIM loop (the baseline the fast path is measured against)."""
    from omega0.data.keys import STATE

    feats = policy.encode_observation(obs)
    c, m, p, _ = policy.condition(feats, obs[STATE].float(), video=False)  # the state comes normalized
    prepared = policy.dit.prepare(c, m, p)
    return policy.schedule.ddim_sample_reference(lambda z, t, clean: policy.dit(z, t, clean, prepared=prepared),
                                                 noise, steps=steps)


def _trained_like(policy) -> None:
    """Random weights in the zero-initialized adaLN and output layers, so that the DiT's output
    (and the fast-vs-reference difference) is not trivially zero."""
    g = torch.Generator().manual_seed(1)
    for blk in policy.dit.blocks:
        blk.ada[1].weight.data.normal_(0.0, 0.02, generator=g)
    for lin in (policy.dit.final_ada[1], policy.dit.out):
        lin.weight.data.normal_(0.0, 0.02, generator=g)


def bench_sim(iters: int, train_iters: int) -> dict:
    from omega0.data.keys import ACTION, IMAGE_EGO, STATE, TASK
    from omega0.embodiment import get_embodiment
    from omega0.models import Omega0Policy, get_config

    cfg = get_config("sim")
    emb = get_embodiment(cfg.embodiment)
    torch.manual_seed(0)
    policy = Omega0Policy(cfg, _norm_stats(emb)).eval()
    _trained_like(policy)
    size = cfg.encoders.vjepa.crop_size
    g = torch.Generator().manual_seed(0)
    obs = {IMAGE_EGO: torch.randint(0, 256, (1, size, size, 3), dtype=torch.uint8, generator=g),
           STATE: torch.randn(1, emb.state_dim, generator=g), TASK: ["pick up the apple and place it into the basket"]}
    obs[STATE] = torch.as_tensor(policy.norm_stats.normalize_state(obs[STATE])).float()  # as the executor passes it
    out: dict = {"steps": {}}
    with torch.no_grad():
        feats = policy.encode_observation(obs)
        state = obs[STATE]
        cond = policy.condition(feats, state, video=False)
        enc_ms = _median_ms(lambda: policy.encode_observation(obs), iters)
        pred_ms = _median_ms(lambda: policy.condition(feats, state, video=False), iters)
        c, m, p, _ = cond
        for steps in (5, 10, 20):
            noise = torch.randn(1, cfg.horizon, emb.action_dim, generator=g)
            dit_ms = _median_ms(partial(_dit_loop, policy, c, m, p, noise, steps), iters)
            cpu: list = []
            best: list = []
            total_ms = _median_ms(partial(policy.sample_actions, obs, noise=noise, steps=steps), iters, cpu=cpu,
                                  best=best)
            ref_ms = _median_ms(partial(_reference_update, policy, obs, noise, steps), iters)
            diff = float((policy.sample_actions(obs, noise=noise, steps=steps)
                          - _reference_update(policy, obs, noise, steps)).abs().max())
            out["steps"][steps] = {"encoders_ms": enc_ms, "predictor_ms": pred_ms, "dit_ms": dit_ms,
                                   "update_ms": total_ms, "update_cpu_ms": cpu[0], "update_min_ms": best[0],
                                   "update_ms_reference": ref_ms, "max_abs_diff": diff}
    # training step on cached features, batch 32
    B = 32
    raw = {IMAGE_EGO: torch.randint(0, 256, (B, size, size, 3), dtype=torch.uint8, generator=g),
           f"future.{IMAGE_EGO}": torch.randint(0, 256, (B, cfg.future_frames, size, size, 3), dtype=torch.uint8,
                                                generator=g),
           TASK: ["pick up the apple and place it into the basket"] * B}
    with torch.no_grad():
        batch = dict(policy.encode_observation(raw, future=True))
    batch[STATE] = torch.randn(B, emb.state_dim, generator=g)
    batch[ACTION] = torch.randn(B, cfg.horizon, emb.action_dim, generator=g)
    policy.train()
    opt = torch.optim.AdamW([q for q in policy.parameters() if q.requires_grad], lr=1e-4)

    def step():
        loss, _ = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    cpu = []
    out["train_step_ms"] = _median_ms(step, train_iters, warmup=2, cpu=cpu)
    out["train_step_cpu_ms"] = cpu[0]
    out["trainable_params"] = sum(q.numel() for q in policy.parameters() if q.requires_grad)
    return out


def bench_onnx(iters: int, threads: int) -> dict:
    """The same `sim` update (random weights, as bench_sim builds them) through the exported ONNX
    graph (omega0 export onnx, ONNX Runtime, `threads` intra-op threads) and through PyTorch,
    timed alternately in this one run at the export's 10 DDIM steps."""
    import tempfile
    from pathlib import Path

    from omega0.data.keys import IMAGE_EGO, STATE, TASK
    from omega0.embodiment import get_embodiment
    from omega0.export.onnx import OnnxPolicy, export_onnx
    from omega0.models import Omega0Policy, get_config

    cfg = get_config("sim")
    emb = get_embodiment(cfg.embodiment)
    torch.manual_seed(0)
    policy = Omega0Policy(cfg, _norm_stats(emb)).eval()
    _trained_like(policy)
    size = cfg.encoders.vjepa.crop_size
    g = torch.Generator().manual_seed(0)
    obs = {IMAGE_EGO: torch.randint(0, 256, (1, size, size, 3), dtype=torch.uint8, generator=g),
           STATE: torch.randn(1, emb.state_dim, generator=g), TASK: ["pick up the apple and place it into the basket"]}
    obs[STATE] = torch.as_tensor(policy.norm_stats.normalize_state(obs[STATE])).float()
    noise = torch.randn(1, cfg.horizon, emb.action_dim, generator=g)
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = policy.save_pretrained(Path(tmp) / "ckpt")
        t0 = time.perf_counter()
        export_onnx(ckpt, Path(tmp) / "onnx", steps=10)
        export_s = time.perf_counter() - t0
        onnx_policy = OnnxPolicy(Path(tmp) / "onnx", threads=threads)
        torch.set_num_threads(threads)
        with torch.inference_mode():
            diff = float((onnx_policy.sample_actions(obs, noise=noise)
                          - policy.sample_actions(obs, noise=noise, steps=10)).abs().max())
            med = {"torch": [], "onnx": []}
            best = {"torch": [], "onnx": []}
            for _ in range(3):  # alternating rounds: the machine's load hits both alike
                for name, fn in (("torch", lambda: policy.sample_actions(obs, noise=noise, steps=10)),
                                 ("onnx", lambda: onnx_policy.sample_actions(obs, noise=noise))):
                    mins: list = []
                    med[name].append(_median_ms(fn, max(iters // 3, 5), best=mins))
                    best[name].append(mins[0])
    return {"update_ms_torch": min(med["torch"]), "update_ms_onnx": min(med["onnx"]),
            "update_min_ms_torch": min(best["torch"]), "update_min_ms_onnx": min(best["onnx"]),
            "onnx_max_abs_diff": diff, "export_s": export_s}


def bench_full_flops() -> dict:
    from omega0.models.summary import PAPER_FORWARD_S, implied_h100_seconds, summarize

    s = summarize("full")
    return {"gflops": s.gflops, "total_gflops": s.total_gflops, "trainable_params": s.trainable,
            "implied_h100_ms": implied_h100_seconds(s.total_gflops) * 1e3, "paper_ms": PAPER_FORWARD_S * 1e3}


def bench_sim_flop_bound(iters: int = 2000) -> dict:
    """The sim update's FLOPs (meta device) and the time they take at this CPU's measured matmul rate
    on the DiT's own shapes (its MLP over 25 tokens): a floor no per-op overhead removal goes below."""
    from omega0.models.summary import summarize

    s = summarize("sim")
    g = torch.Generator().manual_seed(0)
    x, w1, b1 = torch.randn(25, 128, generator=g), torch.randn(512, 128, generator=g), torch.randn(512, generator=g)
    h, w2, b2 = torch.randn(25, 512, generator=g), torch.randn(128, 512, generator=g), torch.randn(128, generator=g)
    ms = _median_ms(lambda: (torch.addmm(b1, x, w1.t()), torch.addmm(b2, h, w2.t())), iters)
    rate = 2 * 2 * 25 * 128 * 512 / (ms * 1e-3) / 1e9  # GFLOP/s
    return {"gflops": s.gflops, "total_gflops": s.total_gflops, "matmul_gflops_per_s": rate,
            "update_ms_flop_bound": s.total_gflops / rate * 1e3}


def bench_full_device(device: str, iters: int) -> dict:
    """The full preset at full size, random weights, bf16, on ``device`` (a GPU)."""
    from omega0.data.keys import IMAGE_EGO, STATE, TASK
    from omega0.embodiment import get_embodiment
    from omega0.models import Omega0Policy, get_config

    cfg = get_config("full", **{"encoders.vlm.source": "standin", "encoders.vlm.dim": 2048,
                                "encoders.vlm.tokens": 64})
    emb = get_embodiment(cfg.embodiment)
    policy = Omega0Policy(cfg, _norm_stats(emb)).to(device=device, dtype=torch.bfloat16).eval()
    obs = {IMAGE_EGO: torch.randint(0, 256, (1, 256, 256, 3), dtype=torch.uint8), STATE: torch.randn(1, emb.state_dim),
           TASK: ["pick up the apple and place it into the basket"]}
    obs[STATE] = torch.as_tensor(policy.norm_stats.normalize_state(obs[STATE])).float()  # as the executor passes it

    def run():
        policy.sample_actions(obs)
        torch.cuda.synchronize()

    with torch.no_grad(), torch.autocast(device_type="cuda", dtype=torch.bfloat16):
        ms = _median_ms(run, iters)
    return {"device": torch.cuda.get_device_name(), "update_ms": ms,
            "note": "VLM prefix = the random stand-in (the Qwen3-VL-2B forward is not included)"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="last printed line = one JSON object")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--train-iters", type=int, default=10)
    ap.add_argument("--full-device", default=None, help="also time the full preset on this device (e.g. cuda)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)

    load0 = os.getloadavg()[0]
    sim = bench_sim(args.iters, args.train_iters)
    full = bench_full_flops()
    bound = bench_sim_flop_bound()
    onnx = bench_onnx(args.iters, args.threads)
    bound_again = bench_sim_flop_bound()  # the floor measured again after the ONNX timings (load moves)
    load1 = os.getloadavg()[0]
    print(f"sim preset, one policy update, {args.threads} CPU threads, median of {args.iters} (ms); no GPU used")
    print(f"machine load average {load0:.1f} -> {load1:.1f} on {os.cpu_count()} cores "
          "(wall times are inflated when the load exceeds the cores; 'cpu' = process CPU ms per call)")
    print(f"{'DDIM steps':>10} {'encoders':>10} {'predictor':>10} {'DiT x steps':>12} {'update':>10} "
          f"{'fastest':>10} {'cpu':>10} {'reference':>10} {'ratio':>7} {'max|diff|':>10}")
    for steps, r in sim["steps"].items():
        print(f"{steps:>10} {r['encoders_ms']:>10.2f} {r['predictor_ms']:>10.2f} {r['dit_ms']:>12.2f} "
              f"{r['update_ms']:>10.2f} {r['update_min_ms']:>10.2f} {r['update_cpu_ms']:>10.2f} "
              f"{r['update_ms_reference']:>10.2f} {r['update_ms_reference'] / r['update_ms']:>6.2f}x "
              f"{r['max_abs_diff']:>10.1e}")
    u10 = sim["steps"][10]["update_ms"]
    print("'DiT x steps' = the DiT's prepare + DDIM loop; 'reference' = the whole update as first written "
          "(adaLN per step, float64 DDIM); max|diff| = the two updates' largest chunk difference (normalized units)")
    print(f"goal <= 12 ms at 10 steps: {'met' if u10 <= 12 else 'NOT met'} ({u10:.1f} ms; reference "
          f"{sim['steps'][10]['update_ms_reference']:.1f} ms)")
    print(f"sim update: {bound['total_gflops'] * 1e3:.0f} MFLOP ("
          + ", ".join(f"{k} {v * 1e3:.0f}" for k, v in bound["gflops"].items())
          + f"); this CPU's matmul rate on the DiT's MLP shapes: {bound['matmul_gflops_per_s']:.1f} GFLOP/s -> "
          f"{bound['update_ms_flop_bound']:.1f} ms for the FLOPs alone (the update's floor at this rate)")
    floor = min(bound["update_ms_flop_bound"], bound_again["update_ms_flop_bound"])
    print(f"backends at 10 DDIM steps, timed alternately (best of 3 rounds' medians): PyTorch "
          f"{onnx['update_ms_torch']:.2f} ms, ONNX Runtime {onnx['update_ms_onnx']:.2f} ms "
          f"(fastest calls {onnx['update_min_ms_torch']:.2f} / {onnx['update_min_ms_onnx']:.2f} ms); FLOP floor "
          f"{floor:.2f} ms -> ONNX at {onnx['update_ms_onnx'] / floor:.2f}x the floor (goal <= 1.3x), "
          f"PyTorch at {onnx['update_ms_torch'] / floor:.2f}x; max|ONNX - PyTorch| = {onnx['onnx_max_abs_diff']:.1e} "
          f"(export {onnx['export_s']:.1f} s)")
    print(f"sim training step, batch 32, cached features (fwd+bwd+AdamW): {sim['train_step_ms']:.0f} ms "
          f"(cpu {sim['train_step_cpu_ms']:.0f} ms; goal <= 500 ms); {sim['trainable_params']:,} trainable parameters")
    print(f"full preset: {full['total_gflops']:.0f} GFLOP per update -> {full['implied_h100_ms']:.2f} ms on an H100 "
          f"at 40% of 989 TFLOPS bf16 (paper: {full['paper_ms']:.0f} ms per forward pass)")
    for k, v in full["gflops"].items():
        print(f"    {k:<24}{v:>10.1f} GFLOP")
    result = {"update_ms": u10, "update_ms_reference": sim["steps"][10]["update_ms_reference"],
              "update_speedup": sim["steps"][10]["update_ms_reference"] / u10,
              "update_max_abs_diff": sim["steps"][10]["max_abs_diff"], "full_gflops_per_update": full["total_gflops"],
              "update_ms_by_steps": {str(k): v["update_ms"] for k, v in sim["steps"].items()},
              "split_ms_10_steps": {k: sim["steps"][10][k] for k in ("encoders_ms", "predictor_ms", "dit_ms")},
              "update_cpu_ms": sim["steps"][10]["update_cpu_ms"], "update_min_ms": sim["steps"][10]["update_min_ms"],
              "train_step_ms_b32": sim["train_step_ms"], "train_step_cpu_ms_b32": sim["train_step_cpu_ms"],
              "load_average": [load0, load1], "full_implied_h100_ms": full["implied_h100_ms"],
              "paper_forward_ms": full["paper_ms"], "threads": args.threads,
              "sim_gflops_per_update": bound["total_gflops"], "matmul_gflops_per_s": bound["matmul_gflops_per_s"],
              "update_ms_flop_bound": floor, "update_ms_flop_bound_runs": [bound["update_ms_flop_bound"],
                                                                            bound_again["update_ms_flop_bound"]],
              "update_ms_torch": onnx["update_ms_torch"], "update_ms_onnx": onnx["update_ms_onnx"],
              "update_min_ms_torch": onnx["update_min_ms_torch"], "update_min_ms_onnx": onnx["update_min_ms_onnx"],
              "onnx_over_floor": onnx["update_ms_onnx"] / floor, "torch_over_floor": onnx["update_ms_torch"] / floor,
              "onnx_max_abs_diff": onnx["onnx_max_abs_diff"], "onnx_export_s": onnx["export_s"]}
    if args.full_device:
        dev = bench_full_device(args.full_device, args.iters)
        print(f"full preset on {dev['device']}: {dev['update_ms']:.1f} ms per update (bf16; {dev['note']})")
        result["full_device"] = dev
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
