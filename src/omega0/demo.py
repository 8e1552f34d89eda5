"""`make demo`: the embedded benchmark end to end, on one CPU machine, with nothing downloaded.

Every step is an `omega0` command, printed before it runs, so the demo doubles as a
walk-through of the CLI:

 1. record expert demonstrations in the MuJoCo household through the latent controller
    (`omega0 sim collect`), one dataset per task, merged (`omega0 sim merge`);
 2. validate the dataset, compute its statistics, print its summary (`omega0 data ...`);
 3. fit and evaluate the whole-body FAST tokenizer (`omega0 tokenizer ...`);
 4. precompute the frozen encoders' features (`omega0 cache build`);
 5. train Stage 2, then Stage 3 from it (`omega0 train ...`);
 6. evaluate closed-loop: the expert, open-loop replay of its latents, the checkpoint just
    trained and the policy omega0 ships, through the receding-horizon executor (`omega0 eval
    rollout`, seeds 7000.., unseen in training), and score the checkpoint's per-trial CSV
    (`omega0 eval score`).

Every number printed was computed by this run. The sizes are small so that the demo
finishes in minutes on 2 cores: a policy trained this briefly is far from the expert (the
shipped policy row shows what the full recipe, `make sim-policy`, reaches), and the report
says what it measured.
`--quick` shrinks it further (a smoke run); `--episodes`, `--steps` and `--trials` grow it.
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

from omega0.sim.assets import shipped_policy_dir, shipped_vision_dir
from omega0.training.checkpoint import latest_checkpoint

DEFAULT_TASKS = ("pick_and_place", "wipe_table")


# Seconds per unit of each step, measured on a fresh clone on this project's 2-core CPU machine
# (2026-12-21, `make demo` at its default sizes): the estimate of the time left.
SECONDS_PER_UNIT = {
    "collect": 8.6,  # per episode
    "merge": 1.6,  # per episode
    "data": 4.0, "tokenizer": 9.3, "cache": 76.0,  # per command
    "train": 0.5,  # per step
    "eval": 3.4, "eval policy": 16.0,  # per trial: the expert (early success), a policy (to the time limit)
}


class Progress:
    """The demo's steps in order, each (kind, units); before each step it prints how far the demo
    is and about how long is left: the remaining steps' measured seconds per unit, scaled by how much
    faster or slower this run has been so far."""

    def __init__(self, plan: list[tuple[str, float]]):
        self.plan, self.done, self.spent, self.t0 = plan, 0, 0.0, time.perf_counter()

    def _expected(self, steps) -> float:
        return sum(SECONDS_PER_UNIT[kind] * units for kind, units in steps)

    def start(self) -> str:
        done = self._expected(self.plan[: self.done])
        pace = min(3.0, max(0.5, self.spent / done)) if self.done and done > 0 else 1.0
        left = pace * self._expected(self.plan[self.done:])
        return (f"[step {self.done + 1}/{len(self.plan)}, {self.spent / 60:.1f} min so far, "
                f"about {left / 60:.0f} min left]")

    def finish(self) -> None:
        self.done += 1
        self.spent = time.perf_counter() - self.t0


def _run(cmd: list[str], log: list[str], progress: Progress, capture: bool = False) -> str:
    shown = "omega0 " + " ".join(shlex.quote(c) for c in cmd)
    print(f"\n{progress.start()}\n$ {shown}", flush=True)
    log.append(shown)
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "omega0.cli", *cmd],
        stdout=subprocess.PIPE if capture else None,
        text=True,
    )
    if capture and proc.stdout:
        print(proc.stdout, end="")
    if proc.returncode != 0:
        raise SystemExit(f"demo: step failed with exit code {proc.returncode}: {shown}")
    progress.finish()
    print(f"  ({time.perf_counter() - t0:.1f} s)", flush=True)
    return proc.stdout or ""


def _last_json(text: str) -> dict:
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise SystemExit("demo: a step did not print its JSON summary")


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    tasks = [t for t in args.tasks.split(",") if t]
    log: list[str] = []
    t_start = time.perf_counter()

    print("omega0 demo: the embedded MuJoCo household benchmark, end to end")
    print(f"tasks: {', '.join(tasks)}; {args.episodes} demonstrations each; {args.steps} Stage-3 steps; "
          f"{args.trials} trials per task and policy; working folder {out}")
    shipped = shipped_policy_dir().is_dir()
    progress = _progress(args, tasks, shipped)

    def run(cmd: list[str], capture: bool = False) -> str:
        return _run(cmd, log, progress, capture=capture)

    data, collected = _demonstrations(run, args, tasks, out)
    tok_report = _dataset_and_tokenizer(run, data, out)
    checkpoint = _train(run, args, data, out)
    reports = _evaluate(run, args, tasks, out, checkpoint, shipped)
    _summary(collected, tok_report, reports)
    print(f"\nfinished in {time.perf_counter() - t_start:.0f} s; outputs in {out}")
    (out / "commands.txt").write_text("\n".join(log) + "\n")
    return 0


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m omega0.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="outputs/demo", help="working folder (replaced)")
    ap.add_argument("--tasks", default=",".join(DEFAULT_TASKS), help="comma-separated task names")
    ap.add_argument("--episodes", type=int, default=8, help="expert demonstrations per task")
    ap.add_argument("--steps", type=int, default=300, help="Stage-3 training steps (Stage 2 gets half)")
    ap.add_argument("--trials", type=int, default=3, help="closed-loop trials per task and policy")
    ap.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)))
    ap.add_argument("--quick", action="store_true", help="a smoke run: 2 episodes, 20 steps, 1 trial")
    args = ap.parse_args(argv)
    if args.quick:
        args.episodes, args.steps, args.trials = 2, 20, 1
    return args


def _progress(args: argparse.Namespace, tasks: list[str], shipped: bool) -> Progress:
    """The steps main runs, in order, with their sizes (for the time-left estimate)."""
    n_trials = len(tasks) * args.trials
    return Progress(
        [("collect", args.episodes)] * len(tasks) + [("merge", args.episodes * len(tasks))] * (len(tasks) > 1)
        + [("data", 1)] * 3 + [("tokenizer", 1)] * 2 + [("cache", 1)]
        + [("train", max(2, args.steps // 2)), ("train", args.steps)]
        + [("eval", n_trials)] * 2 + [("eval policy", n_trials)] * (2 if shipped else 1) + [("data", 1)])


def _demonstrations(run, args: argparse.Namespace, tasks: list[str], out: Path) -> tuple[Path, dict]:
    """1. Demonstrations through the latent controller, one dataset (merged when several tasks)."""
    parts = []
    collected = {}
    for i, task in enumerate(tasks):
        part = out / f"data_{task}"
        text = run(["sim", "collect", "--task", task, "--episodes", str(args.episodes), "--out", str(part),
                    "--workers", str(args.workers), "--seed", str(1000 * (i + 1)), "--json"], capture=True)
        collected[task] = _last_json(text)
        parts.append(str(part))
    data = out / "data"
    if len(parts) > 1:
        run(["sim", "merge", str(data), *parts])
    else:
        Path(parts[0]).rename(data)
    return data, collected


def _dataset_and_tokenizer(run, data: Path, out: Path) -> dict:
    """2. The dataset checked and described; 3. the whole-body FAST tokenizer fitted on it (its report)."""
    run(["data", "validate", str(data)])
    run(["data", "stats", str(data)])
    run(["data", "info", str(data)])
    tok = out / "tokenizer"
    # Chunks 4 frames apart: consecutive ones overlap in 24 of 25 frames (the fit is 3x faster, the same
    # tokens per chunk and L1 on this data).
    run(["tokenizer", "fit", "--dataset", str(data), "--out", str(tok), "--stride", "4"])
    return _last_json(run(["tokenizer", "eval", "--tokenizer", str(tok), "--dataset", str(data), "--json"],
                          capture=True))


def _train(run, args: argparse.Namespace, data: Path, out: Path) -> Path:
    """4. Frozen features, computed once; 5. Stage 2, then Stage 3 (training-time RTC) from it."""
    # The demo trains ω-0_Ego (egocentric images only), so only the ego view is encoded.
    # The V-JEPA encoder is the sim preset's self-supervised one that ships with omega0 (omega0 train vision).
    view = "observation.images.ego"
    init = [f"vision_init={shipped_vision_dir()}"] if shipped_vision_dir().is_dir() else []
    run(["cache", "build", "--dataset", str(data), "--encoder", "all", "--config", "sim", "--views", view, *init])
    s2, s3 = out / "stage2", out / "stage3"
    run(["train", "stage2", "--config", "sim", "--dataset", str(data), "--out", str(s2),
         "--steps", str(max(2, args.steps // 2)), f"views={view}", "val_every=0", *init])
    run(["train", "stage3", "--config", "sim", "--dataset", str(data), "--out", str(s3),
         "--steps", str(args.steps), "--init-from", str(latest_checkpoint(s2)), f"views={view}", "val_every=0"])
    return latest_checkpoint(s3)


def _evaluate(run, args: argparse.Namespace, tasks: list[str], out: Path, checkpoint: Path, shipped: bool) -> dict:
    """6. Closed-loop evaluation with the paper's metrics: the expert, replay, the demo's briefly trained
    checkpoint and the policy omega0 ships (`make sim-policy` trains it), through the same command
    (--policy checkpoint without --checkpoint loads the shipped one)."""
    reports = {}
    runs = [("expert", []), ("replay", []), ("checkpoint", ["--checkpoint", str(checkpoint)])]
    if shipped:
        runs.append(("shipped", []))
    filmed = "shipped" if shipped else "checkpoint"  # one video per task, of the policy that can do something
    for name, extra in runs:
        policy = "checkpoint" if name == "shipped" else name
        cmd = ["eval", "rollout", "--policy", policy, "--tasks", ",".join(tasks), "--trials", str(args.trials),
               "--seed", "7000", "--out", str(out / f"eval_{name}"), "--workers", str(args.workers), "--json", *extra]
        if name != filmed:
            cmd.append("--no-video")
        reports[name] = _last_json(run(cmd, capture=True))
    run(["eval", "score", str(out / "eval_checkpoint" / "trials.csv"), "--plot",
         str(out / "eval_checkpoint" / "plots")])
    return reports


def _summary(collected: dict, tok_report: dict, reports: dict) -> None:
    print("\n== summary (all computed by this run)")
    for task, c in collected.items():
        print(f"collect {task}: {json.dumps(c)}")
    print(f"tokenizer: tokens/chunk {tok_report.get('tokens_per_chunk')}, L1 {tok_report.get('l1')}")
    print(f"{'policy':<12} {'success %':>9} {'score':>12} {'progress %':>10}")
    for policy, rep in reports.items():
        o = rep["overall"]
        print(f"{policy:<12} {o['success_rate']:>9.1f} {o['score']:>7.2f} / {o['score_max']:<3} {o['progress']:>10.1f}")


if __name__ == "__main__":
    sys.exit(main())
