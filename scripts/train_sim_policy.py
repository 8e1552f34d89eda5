"""Train the ω-0_Ego `sim` policy that omega0 ships, from nothing: `make sim-policy`.

    .venv/bin/python scripts/train_sim_policy.py [--out outputs/sim_policy] [--steps 20000] [--vision DIR] [--install]

Every step is an `omega0` command, printed before it runs (the same commands work by hand):

 1. record expert demonstrations through the latent controller, one dataset per task, with
    DART noise on the executed latent (`omega0 sim collect --action-noise 0.08`): pick_and_place
    120 attempts at seeds 20000.. and 120 more at 21000.. with the grasp stance jittered by ±7 cm
    (`--stance-jitter 0.07`); the other three tasks 30 attempts each at seeds 30000..;
 2. pretrain the sim preset's V-JEPA encoder on their ego images (`omega0 train vision`), or,
    with --vision DIR (e.g. the shipped src/omega0/sim/assets/vision), use that encoder;
 3. build the frozen-feature caches (`omega0 cache build`: V-JEPA, T5, streamed Wan);
 4. train Stage 3 on the four datasets, one multi-task model (`omega0 train stage3`; with
    --init-from DIR, starting from that checkpoint's weights);
 5. with --install, copy the final checkpoint and the vision encoder into
    src/omega0/sim/assets/{policy,vision}, where `omega0 eval rollout --policy checkpoint`
    finds them by default.

Evaluation seeds (README) start at 7000 and never overlap the training seeds. What this recipe
reached when it was last run to the end, before the second pick_and_place set was added (3 of 40
trials, all on put_clothes_into_bucket; 82 min of training with --vision src/omega0/sim/assets/vision),
and what 4,000 steps from that policy on today's data reached (2 of 40, --init-from), are in the
README, "Learning on the benchmark".
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EGO = "observation.images.ego"
# (dataset name, task, episodes, first seed, stance jitter in m). The jitter varies where the expert
# stands to grasp (ScriptedExpert.jittered): a policy trained on exact stances only walked to its grasp
# stance 10-17 cm off and then reached where the apple would have been from the right stance.
DATA = (("pick_and_place", "pick_and_place", 120, 20_000, 0.0),
        ("pick_and_place_jitter", "pick_and_place", 120, 21_000, 0.07),
        ("wipe_table", "wipe_table", 30, 30_000, 0.0),
        ("put_apple_and_close_drawer", "put_apple_and_close_drawer", 30, 30_000, 0.0),
        ("put_clothes_into_bucket", "put_clothes_into_bucket", 30, 30_000, 0.0))
ACTION_NOISE = 0.08  # DART: noise on the executed latent, the clean corrective latent recorded
TRAIN = ("lr=1e-3", "warmup_steps=300", "batch_size=32", "val_every=2000", "save_every=2000")


def run(*args: str) -> None:
    print("\n$ omega0 " + " ".join(shlex.quote(a) for a in args), flush=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omega0.cli", *args], check=True)
    print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="outputs/sim_policy")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--vision", default=None, help="a pretrained sim V-JEPA encoder to use instead of training one")
    ap.add_argument("--init-from", default=None, metavar="DIR",
                    help="start Stage 3 from this checkpoint (e.g. the shipped policy) instead of random weights")
    ap.add_argument("--install", action="store_true", help="copy the result into src/omega0/sim/assets")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    data = out / "data"
    roots = []
    for name, task, episodes, seed, jitter in DATA:
        root = data / name
        if not root.exists():
            run("sim", "collect", "--task", task, "--episodes", str(episodes), "--seed", str(seed), "--out", str(root),
                "--workers", str(args.workers), "--no-replay-check", "--action-noise", str(ACTION_NOISE),
                *(["--stance-jitter", str(jitter)] if jitter else []))
        roots.append(str(root))
    vision = Path(args.vision) if args.vision else out / "vision"
    if not vision.exists():
        run("train", "vision", *[a for r in roots for a in ("--dataset", r)], "--out", str(vision),
            "--steps", "3000", "--frame-stride", "3")
    if not any(vision.glob("*.safetensors")):
        raise SystemExit(f"train_sim_policy: {vision} holds no vision encoder weights")
    init = f"vision_init={vision.resolve()}"
    for r in roots:
        run("cache", "build", "--dataset", r, "--encoder", "all", "--config", "sim", "--views", EGO, init)
    run_dir = out / "stage3"
    run("train", "stage3", "--config", "sim", *[a for r in roots for a in ("--dataset", r)], "--out", str(run_dir),
        "--steps", str(args.steps), init, *TRAIN,
        *(["--init-from", args.init_from] if args.init_from and not run_dir.exists() else []),
        *(["--resume", str(run_dir)] if run_dir.exists() else []))
    if args.install:
        from omega0.training.checkpoint import latest_checkpoint

        ckpt = latest_checkpoint(run_dir)
        assets = ROOT / "src" / "omega0" / "sim" / "assets"
        for src, name in ((ckpt, "policy"), (vision, "vision")):
            dst = assets / name
            if dst.resolve() == Path(src).resolve():
                continue
            tmp = assets / f".{name}.tmp"
            shutil.rmtree(tmp, ignore_errors=True)
            shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("optimizer*", "ema*", "rng*", "trainer_state*",
                                                                     "scheduler*", "train_model*"))
            shutil.rmtree(dst, ignore_errors=True)
            os.replace(tmp, dst)
            print(f"installed {src} -> {dst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
