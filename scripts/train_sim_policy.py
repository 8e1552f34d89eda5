"""Train the ω-0_Ego `sim` policy that omega0 ships, from nothing: `make sim-policy`.

    .venv/bin/python scripts/train_sim_policy.py [--out outputs/sim_policy] [--steps 20000]
        [--finetune-steps 4000] [--vision DIR] [--finetune-from DIR] [--install]

Every step is an `omega0` command, printed before it runs (the same commands work by hand):

 1. record expert demonstrations through the latent controller, one dataset per task, with
    DART noise on the executed latent (`omega0 sim collect --action-noise 0.08`): pick_and_place
    60 attempts at seeds 20000.., the other three tasks 30 attempts each at seeds 30000.., and
    120 more pick_and_place attempts at seeds 22000.. with the grasp stance jittered by ±12 cm
    (`--stance-jitter 0.12`);
 2. pretrain the sim preset's V-JEPA encoder on their ego images (`omega0 train vision`), or,
    with --vision DIR (e.g. the shipped src/omega0/sim/assets/vision), use that encoder;
 3. build the frozen-feature caches (`omega0 cache build`: V-JEPA, T5, streamed Wan);
 4. train Stage 3 from random weights on the four plain datasets, one multi-task model
    (`omega0 train stage3`, --steps);
 5. fine-tune it on all five datasets, the jittered one included, with the sampling temperature
    set to 0 (`--init-from` step 4's checkpoint, --finetune-steps, `model.diffusion.sample_noise_scale=0`);
    with --finetune-from DIR, step 4 is skipped and DIR (e.g. the shipped policy) is fine-tuned;
 6. with --install, copy the final checkpoint and the vision encoder into
    src/omega0/sim/assets/{policy,vision}, where `omega0 eval rollout --policy checkpoint`
    finds them by default.

Evaluation seeds (README) start at 7000 and never overlap the training seeds. How the shipped
policy was made with this recipe (steps 4 and 5 on different days) and what it reached are in the
README, "Learning on the benchmark", item 5.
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
# (dataset name, task, episodes, first seed, stance jitter in m, in step 4's data). The jitter varies where
# the expert stands to grasp (ScriptedExpert.jittered): a policy trained on exact stances only walked to its
# grasp stance 10-27 cm off and then reached where the apple would have been from the right stance.
# The order is the order of the --dataset flags (the mixture sampler and the merged stats follow it).
DATA = (("pick_and_place_jitter12", "pick_and_place", 120, 22_000, 0.12, False),
        ("pick_and_place", "pick_and_place", 60, 20_000, 0.0, True),
        ("wipe_table", "wipe_table", 30, 30_000, 0.0, True),
        ("put_apple_and_close_drawer", "put_apple_and_close_drawer", 30, 30_000, 0.0, True),
        ("put_clothes_into_bucket", "put_clothes_into_bucket", 30, 30_000, 0.0, True))
ACTION_NOISE = 0.08  # DART: noise on the executed latent, the clean corrective latent recorded
TRAIN = ("lr=1e-3", "warmup_steps=300", "batch_size=32", "val_every=2000", "save_every=2000")
FINETUNE = ("lr=1e-3", "warmup_steps=300", "batch_size=32", "val_every=1000", "save_every=1000",
            "model.diffusion.sample_noise_scale=0")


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
    ap.add_argument("--finetune-steps", type=int, default=4_000, help="step 5's steps (0: skip the fine-tune)")
    ap.add_argument("--finetune-from", default=None, metavar="DIR",
                    help="skip step 4 and fine-tune this checkpoint (e.g. the shipped policy)")
    ap.add_argument("--install", action="store_true", help="copy the result into src/omega0/sim/assets")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    data = out / "data"
    roots, base_roots = [], []
    for name, task, episodes, seed, jitter, in_base in DATA:
        root = data / name
        if not root.exists():
            run("sim", "collect", "--task", task, "--episodes", str(episodes), "--seed", str(seed), "--out", str(root),
                "--workers", str(args.workers), "--no-replay-check", "--action-noise", str(ACTION_NOISE),
                *(["--stance-jitter", str(jitter)] if jitter else []))
        roots.append(str(root))
        if in_base:
            base_roots.append(str(root))
    vision = Path(args.vision) if args.vision else out / "vision"
    if not vision.exists():
        run("train", "vision", *[a for r in roots for a in ("--dataset", r)], "--out", str(vision),
            "--steps", "3000", "--frame-stride", "3")
    if not any(vision.glob("*.safetensors")):
        raise SystemExit(f"train_sim_policy: {vision} holds no vision encoder weights")
    init = f"vision_init={vision.resolve()}"
    for r in roots:
        run("cache", "build", "--dataset", r, "--encoder", "all", "--config", "sim", "--views", EGO, init)

    def stage3(run_dir: Path, datasets: list[str], steps: int, recipe: tuple[str, ...], init_from: str | None):
        run("train", "stage3", "--config", "sim", *[a for r in datasets for a in ("--dataset", r)],
            "--out", str(run_dir), "--steps", str(steps), init, *recipe,
            *(["--init-from", str(init_from)] if init_from and not run_dir.exists() else []),
            *(["--resume", str(run_dir)] if run_dir.exists() else []))

    from omega0.training.checkpoint import latest_checkpoint

    run_dir = out / "stage3"
    base = args.finetune_from
    if base is None:
        stage3(run_dir, base_roots, args.steps, TRAIN, None)
        base = latest_checkpoint(run_dir)
    if args.finetune_steps:
        run_dir = out / "stage3_finetune"
        stage3(run_dir, roots, args.finetune_steps, FINETUNE, base)
    elif args.finetune_from:
        raise SystemExit("train_sim_policy: --finetune-from with --finetune-steps 0 trains nothing")
    if args.install:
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
