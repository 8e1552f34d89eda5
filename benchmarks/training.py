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

    python benchmarks/training.py [--json] [--batch 32] [--steps 3] [--episodes 3] [--frames 40]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")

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

    from omega0.training.optim import build_optimizer
    from omega0.training.recipes import make_recipe
    from omega0.training.sampler import MixtureSampler
    from omega0.training.trainer import freeze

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    ap.add_argument("--batch", type=int, default=32, help="the sim config's batch")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per setting (after one warm-up)")
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--size", type=int, default=96)
    ap.add_argument("--threads", type=int, default=2)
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
        cached_sps, cached_step = measure(cached_cfg, args.steps)
        cached_rss = peak_rss_mb()
        online_sps, online_step = measure(online_cfg, args.steps)
        online_rss = peak_rss_mb()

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
        }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
