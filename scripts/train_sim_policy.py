"""Train the ω-0_Ego `sim` policy that omega0 ships, from nothing: `make sim-policy`.

    .venv/bin/python scripts/train_sim_policy.py [--out outputs/sim_policy] [--steps 30000]
        [--dagger-steps 6000] [--vision DIR] [--data DIR] [--extra-dataset TASK=DIR ...] [--install]

Every step is an `omega0` command, printed before it runs (the same commands work by hand):

 1. record expert demonstrations through the latent controller, one dataset per task, with
    DART noise on the executed latent (`omega0 sim collect --action-noise 0.08`): pick_and_place
    60 attempts at seeds 20000.. and 120 more at seeds 22000.. with the grasp stance jittered by
    ±12 cm (`--stance-jitter 0.12`); four other tasks 60 attempts each at seeds 30000..;
    retrieve_from_fridge 24 at seeds 31000.. with noise 0.03 and 24 noiseless at seeds 32000..;
 2. pretrain the sim preset's V-JEPA encoder on their ego images (`omega0 train vision`), or,
    with --vision DIR (e.g. the shipped src/omega0/sim/assets/vision), use that encoder;
 3. build the frozen-feature caches (`omega0 cache build`: V-JEPA, T5, streamed Wan);
 4. train Stage 3 from random weights on all datasets, one multi-task model, with balanced task
    sampling (`dataset_weights`: every task the same share of the batches, pick_and_place
    PICK_AND_PLACE_SHARE times that, split among a task's datasets by their frames) and the
    sampling temperature 0 stored with the policy (`model.diffusion.sample_noise_scale=0`);
    --extra-dataset adds datasets to their task's share;
 5. a DAgger round on pick_and_place (`omega0 sim collect --dagger`): step 4's policy drives, the
    privileged expert takes over mid-task and its labels are recorded (40 episodes at seeds 24000..);
 6. train on everything, the round included, from step 4's checkpoint (`--init-from`, --dagger-steps);
 7. with --install, copy the final checkpoint and the vision encoder into
    src/omega0/sim/assets/{policy,vision}, where `omega0 eval rollout --policy checkpoint`
    finds them by default.

The defaults (36,000 steps, about 2 h on one thread at 5 steps/s) are the measured budget's next step:
the recipe was run on 2026-12-24 with --steps 12000 --dagger-steps 4000 (52 min of training) and reached
too little to replace the shipped policy (docs/learning-log.md, "one six-task policy"), whose budget per
task was larger. The shipped policy was made by this script as of commit 599d097 (a four-task base of
20,000 steps, then a 4,000-step fine-tune): `git show 599d097:scripts/train_sim_policy.py`.

Evaluation seeds (README) start at 7000 and never overlap the training seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EGO = "observation.images.ego"
# (dataset name, task, episodes, first seed, stance jitter in m, DART noise). The jitter varies where the expert
# stands to grasp (ScriptedExpert.jittered): a policy trained on exact stances only walked to its grasp stance
# 10-27 cm off and then reached where the apple would have been from the right stance. The fridge expert
# kept 5 of 60 episodes under the others' noise (the handle grasp is narrow), so it gets less noise, and
# as many noiseless episodes beside.
DATA = (("pick_and_place", "pick_and_place", 60, 20_000, 0.0, 0.08),
        ("pick_and_place_jitter12", "pick_and_place", 120, 22_000, 0.12, 0.08),
        ("wipe_table", "wipe_table", 60, 30_000, 0.0, 0.08),
        ("put_apple_and_close_drawer", "put_apple_and_close_drawer", 60, 30_000, 0.0, 0.08),
        ("put_clothes_into_bucket", "put_clothes_into_bucket", 60, 30_000, 0.0, 0.08),
        ("mop_floor", "mop_floor", 60, 30_000, 0.0, 0.08),
        ("retrieve_from_fridge", "retrieve_from_fridge", 24, 31_000, 0.0, 0.03),
        ("retrieve_from_fridge_clean", "retrieve_from_fridge", 24, 32_000, 0.0, 0.0))
ACTION_NOISE = 0.08  # DART: noise on the executed latent, the clean corrective latent recorded (the DAgger round)
# pick_and_place is the main table's task and its data the most varied (jittered stances, DAgger rounds);
# the single-task recipe on it beat the first multi-task one, which gave it a third of the batches.
PICK_AND_PLACE_SHARE = 1.5
DAGGER_EPISODES, DAGGER_SEED = 40, 24_000
TRAIN = ("lr=1e-3", "warmup_steps=300", "batch_size=32", "val_every=2000", "save_every=2000",
         "model.view_mode=ego", "model.diffusion.sample_noise_scale=0")


def run(*args: str) -> None:
    print("\n$ omega0 " + " ".join(shlex.quote(a) for a in args), flush=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "omega0.cli", *args], check=True)
    print(f"  ({time.perf_counter() - t0:.0f} s)", flush=True)


def dataset_frames(root: str | Path) -> int:
    from omega0.data import DatasetMeta

    return int(DatasetMeta.load(root).info["total_frames"])


def balanced_weights(tasks: list[str], frames: list[int],
                     pick_and_place_share: float = PICK_AND_PLACE_SHARE) -> list[float]:
    """Mixture weights of datasets (task, frames): every task the same share (pick_and_place
    `pick_and_place_share` times it), split among one task's datasets in proportion to their frames."""
    task_frames = list(zip(tasks, frames, strict=True))
    totals: dict[str, int] = {}
    for task, frames in task_frames:
        totals[task] = totals.get(task, 0) + frames
    share = {t: (pick_and_place_share if t == "pick_and_place" else 1.0) for t in totals}
    z = sum(share.values())
    return [share[t] / z * frames / totals[t] for t, frames in task_frames]


def record_datasets(data: Path, workers: int) -> tuple[list[str], list[str]]:
    """Step 1: (dataset roots, their tasks), recording a missing dataset with the expert."""
    roots, tasks = [], []
    for name, task, episodes, seed, jitter, noise in DATA:
        root = data / name
        if not root.exists():
            run("sim", "collect", "--task", task, "--episodes", str(episodes), "--seed", str(seed), "--out", str(root),
                "--workers", str(workers), "--no-replay-check",
                *(["--action-noise", str(noise)] if noise else []),
                *(["--stance-jitter", str(jitter)] if jitter else []))
        roots.append(str(root))
        tasks.append(task)
    return roots, tasks


def parse_extra(extra: str) -> tuple[str, str]:
    """--extra-dataset TASK=DIR -> (DIR, TASK), refused unless TASK is the recipe's and DIR a dataset."""
    task, _, root = extra.partition("=")
    if task not in {t for _, t, *_ in DATA} or not Path(root, "meta", "info.json").exists():
        raise SystemExit(f"train_sim_policy: --extra-dataset {extra!r}: expected TASK=DIR with TASK one of the "
                         "recipe's tasks and DIR an ω-HOME dataset (with meta/info.json)")
    return root, task


def prepare_vision(vision: Path, roots: list[str]) -> str:
    """Step 2 (unless given) and 3: the encoder and every dataset's caches; returns the vision_init override."""
    if not vision.exists():
        run("train", "vision", *[a for r in roots for a in ("--dataset", r)], "--out", str(vision),
            "--steps", "3000", "--frame-stride", "3")
    if not any(vision.glob("*.safetensors")):
        raise SystemExit(f"train_sim_policy: {vision} holds no vision encoder weights")
    init = f"vision_init={vision.resolve()}"
    for r in roots:
        build_cache(r, init)
    return init


def build_cache(root: str, init: str) -> None:
    run("cache", "build", "--dataset", root, "--encoder", "all", "--config", "sim", "--views", EGO, init)


def stage3(run_dir: Path, roots: list[str], tasks: list[str], steps: int, init: str, init_from: Path | None) -> Path:
    """Steps 4 and 6: balanced Stage-3 training (resumed where the run has a checkpoint); its last checkpoint."""
    from omega0.training.checkpoint import latest_checkpoint, list_checkpoints

    weights = balanced_weights(tasks, [dataset_frames(r) for r in roots])
    print("mixture weights: " + json.dumps({r: round(w, 4) for r, w in zip(roots, weights, strict=True)}))
    resume = run_dir.is_dir() and bool(list_checkpoints(run_dir))
    run("train", "stage3", "--config", "sim", *[a for r in roots for a in ("--dataset", r)],
        "--out", str(run_dir), "--steps", str(steps), init, *TRAIN,
        "dataset_weights=" + ",".join(f"{w:.6f}" for w in weights),
        *(["--resume", str(run_dir)] if resume else ["--init-from", str(init_from)] if init_from else []))
    return latest_checkpoint(run_dir)


def dagger_round(round_dir: Path, ckpt: Path, episodes: int, workers: int) -> None:
    """Step 5: the policy drives pick_and_place, the expert takes over and labels (kept with the run)."""
    if not round_dir.exists():
        run("sim", "collect", "--task", "pick_and_place", "--dagger", str(ckpt), "--episodes", str(episodes),
            "--seed", str(DAGGER_SEED), "--action-noise", str(ACTION_NOISE), "--workers", str(workers),
            "--out", str(round_dir), "--json")


def install(ckpt: Path, vision: Path) -> None:
    """Step 7: the policy (without its training state) and the encoder into src/omega0/sim/assets."""
    from omega0.fileio import replace_dir

    assets = ROOT / "src" / "omega0" / "sim" / "assets"
    for src, name in ((ckpt, "policy"), (vision, "vision")):
        dst = assets / name
        if dst.resolve() == Path(src).resolve():
            continue
        tmp = assets / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(src, tmp, ignore=shutil.ignore_patterns("optimizer*", "ema*", "rng*", "trainer_state*",
                                                                 "scheduler*", "train_model*"))
        replace_dir(tmp, dst, assets / f".{name}.old")
        print(f"installed {src} -> {dst}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="outputs/sim_policy")
    ap.add_argument("--steps", type=int, default=30_000, help="step 4's steps (measured so far: 12,000)")
    ap.add_argument("--dagger-steps", type=int, default=6_000,
                    help="step 6's steps (0: no DAgger round; measured so far: 4,000)")
    ap.add_argument("--dagger-episodes", type=int, default=DAGGER_EPISODES, help="step 5's episodes")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--vision", default=None, help="a pretrained sim V-JEPA encoder to use instead of training one")
    ap.add_argument("--data", default=None, metavar="DIR",
                    help="where the recorded datasets live (default OUT/data; recorded there when missing)")
    ap.add_argument("--extra-dataset", action="append", default=[], metavar="TASK=DIR",
                    help="one more dataset of TASK (e.g. a DAgger round), sampled within its task's share; repeatable")
    ap.add_argument("--install", action="store_true", help="copy the result into src/omega0/sim/assets")
    args = ap.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    roots, tasks = record_datasets(Path(args.data) if args.data else out / "data", args.workers)
    for root, task in map(parse_extra, args.extra_dataset):
        roots.append(root)
        tasks.append(task)
    vision = Path(args.vision) if args.vision else out / "vision"
    init = prepare_vision(vision, roots)
    ckpt = stage3(out / "stage3", roots, tasks, args.steps, init, None)
    if args.dagger_steps:
        round_dir = out / "dagger" / "pick_and_place_round1"  # depends on the policy: kept with the run
        dagger_round(round_dir, ckpt, args.dagger_episodes, args.workers)
        roots.append(str(round_dir))
        tasks.append("pick_and_place")
        build_cache(str(round_dir), init)
        ckpt = stage3(out / "stage3_dagger1", roots, tasks, args.dagger_steps, init, ckpt)
    if args.install:
        install(ckpt, vision)
    return 0


if __name__ == "__main__":
    sys.exit(main())
