"""`omega0 bench paper`: the paper's main and ablation tables, reproduced on the embedded benchmark.

    omega0 bench paper --table main --scale quick --tasks pick_and_place --out DIR

One command per table. Every row is one multi-task policy trained with one recipe on the same
data (`omega0 train stage3` at the scale's preset and steps; ω-0 rows with the shipped
self-supervised V-JEPA weights where the preset has them, baselines from scratch) and
evaluated with the same protocol: the same tasks, `trials` per task, trial i of seed s on
layout seed s+i for every row, through `omega0 eval rollout`'s own code. Rows whose training
configurations coincide at a preset (e.g. "w/o VLM prefix" on `sim`, which has no VLM prefix;
ω-0 Omni on tasks where it picks the ego view) share one trained model and its trials (the
rollouts are deterministic), and the table says so.

    DIR/data/<task>/                  demonstrations (`omega0 sim collect`), unless --dataset
    DIR/runs/<hash>/                  one training run per distinct configuration
    DIR/rows/<row>/seed-<s>/          trials.csv, trial_status.csv, report.json, videos/<task>.mp4
                                      (first seed)
    DIR/rows/<row>/trials.csv         every trial of the row (trial = seed index x trials + i)
    DIR/<table>.md, <table>.json      the table: rows x (SR [95 % CI], score, progress, the held-out
                                      validation of the row's checkpoint), best in bold, the
                                      paper's numbers beside them
    DIR/<table>_trials.csv            row,task,trial,stage,completed
    DIR/plots/<table>_<metric>.png    per-task bars, one per row

Stopped trials: a trial the runtime's safety guard stopped or that crashed (see `omega0 eval
rollout`) is recorded in the seed's trial_status.csv and carried into the table: the row's
"stopped" column counts them, <table>.json lists them per row (`stopped_trials`), a note under the
table names them, and the command exits 1 unless `--allow-stops` is given (the table is still
written and printed).

Resumable: data, finished training runs and finished evaluations are reused; a training run
that was stopped resumes from its newest checkpoint. Nothing is deleted. `--rows act,dp` runs
some rows only (the table it writes holds those): calls with disjoint rows and the same --out
and --dataset can run side by side, and a last call over all of them reuses their results.

The pre-training data table (`--table data --pretrain-human DIR --pretrain-robot DIR`): Stage 3
alone, and Stage 2 first on human motion (an `omega0 human replay` dataset), without and with
robot data of tasks outside the evaluation (the paper's ω-HOME pool; a pre-training dataset that
holds an evaluated instruction is refused), each Stage 2 at the scale's steps (or
`--pretrain-steps`), then Stage 3 from its last checkpoint. Ego rows only.

    DIR/runs/<hash>/                  also each pre-training (Stage-2) run

Differences from the paper's protocol, as they stand: "w/o RTC" drops training-time RTC only;
every row, that one included, runs through the same executor (its prefix comes from the
simulated delay). The paper's Stage 2 of the "w/o" rows is not known to us beyond "public human
data"; ours is the human-replay dataset alone. Score is over the chosen tasks' stages, not the
paper's 41.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import io
import json
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Row:
    key: str
    label: str
    overrides: tuple[str, ...] = ()  # TrainConfig overrides (model.* included)
    paper: tuple[float, float, float] | None = None  # the paper's SR (%), score (of 41), progress (%)
    pretrain: tuple[str, ...] = ()  # Stage 2 first, on these pre-training sources ("human", "robot")
    checkpoint: str | None = None  # a given row: this trained checkpoint, evaluated as it is (never trained here)

    @property
    def policy(self) -> str:
        for kv in self.overrides:
            if kv.startswith("policy="):
                return kv.split("=", 1)[1]
        return "omega0"


EGO = Row("omega0_ego", "ω-0 Ego", ("model.view_mode=ego",), (79.1, 35.8, 88.7))
OMNI = Row("omega0_omni", "ω-0 Omni", ("model.view_mode=omni",), (81.8, 36.7, 90.3))
TABLES: dict[str, tuple[Row, ...]] = {
    "main": (
        Row("act", "ACT", ("policy=act",), (8.2, 10.6, 32.4)),
        Row("dp", "Diffusion Policy", ("policy=dp",), (15.5, 14.8, 40.6)),
        EGO, OMNI,
    ),
    "ablation": (
        Row("no_state", "w/o robot state", ("model.view_mode=ego", "model.use_state=false"), (60.9, 29.8, 75.6)),
        Row("no_vlm_prefix", "w/o VLM prefix", ("model.view_mode=ego", "model.use_vlm_prefix=false"),
            (66.4, 31.7, 79.8)),
        Row("no_video_query", "w/o video query", ("model.view_mode=ego", "model.use_video_queries=false"),
            (64.5, 30.6, 77.9)),
        Row("no_rtc", "w/o RTC", ("model.view_mode=ego", "rtc=false"), (71.8, 33.4, 84.1)),
        Row("wan_encoder", "Wan as image encoder", ("model.view_mode=ego", "model.image_encoder=wan"),
            (63.6, 30.9, 77.3)),
        EGO, OMNI,
    ),
    # The paper's pre-training data table: Stage 2 on public human motion, without and with real robot
    # data of tasks outside the evaluation (its ω-HOME pool), then Stage 3; plus Stage 3 alone.
    "data": (
        Row("scratch", "ω-0 Ego, Stage 3 only", ("model.view_mode=ego",)),
        Row("pretrain_human", "ω-0 Ego, Stage 2 on human motion", ("model.view_mode=ego",), (79.1, 35.8, 88.7),
            ("human",)),
        Row("pretrain_human_robot", "ω-0 Ego, Stage 2 on human motion + other tasks' robot data",
            ("model.view_mode=ego",), (80.4, 36.9, 89.7), ("human", "robot")),
    ),
}
PRETRAIN_SOURCES = ("human", "robot")


@dataclass(frozen=True)
class Scale:
    """How big a table's runs are. `quick` is sized to finish one table on a few tasks within an
    hour on a 2-core CPU; `full` is the learning recipe's Stage 3 (scripts/train_sim_policy.py:
    20,000 steps at batch 32, lr 1e-3 after 300 warm-up steps), for every row alike, and the ω-0 rows
    sample at its temperature 0 (the baselines have no such setting)."""

    preset: str = "sim"
    episodes: int = 60  # demonstrations collected per task (without --dataset)
    collect_seed: int = 100_000  # demonstration layouts, far from the evaluation seeds
    action_noise: float = 0.08  # DART noise while collecting (the shipped recipe's)
    steps: int = 2000
    pretrain_steps: int | None = None  # the data table's Stage-2 runs (None: `steps`)
    batch_size: int = 32
    trials: int = 10
    max_steps: int | None = None  # per trial (None: the task's time limit)
    train: tuple[str, ...] = ()  # further TrainConfig overrides for every row
    omega0: tuple[str, ...] = ()  # and for the ω-0 rows only


SCALES = {
    "quick": Scale(episodes=10, steps=300, batch_size=16, trials=3),
    # the recipe's ω-0 acts at sampling temperature 0 (README, "Learning on the benchmark", item 7)
    "full": Scale(steps=20_000, train=("lr=1e-3", "warmup_steps=300", "val_every=2000", "save_every=2000"),
                  omega0=("model.diffusion.sample_noise_scale=0",)),
}


@dataclass
class Bench:
    table: str
    tasks: tuple[str, ...]
    out: Path
    scale: Scale
    seeds: tuple[int, ...] = (0,)
    datasets: tuple[str, ...] = ()  # given datasets (else collected into out/data)
    pretrain: dict = field(default_factory=dict)  # the data table's Stage-2 sources: {"human"|"robot": (DIR, ...)}
    rows: tuple[str, ...] = ()  # row keys to run (empty: every row of the table)
    given: tuple[tuple[str, str], ...] = ()  # (label, checkpoint dir): extra rows evaluated as they are, not trained
    video: bool = True
    workers: int = 1
    # The three steps, replaceable (tests); defaults run the real commands.
    collect: Callable | None = None
    train: Callable | None = None
    evaluate: Callable | None = None
    done: list = field(default_factory=list)  # what this call did (for logs and tests)

    def __post_init__(self) -> None:
        if self.table not in TABLES:
            from omega0.registry import unknown_name

            raise unknown_name("table", self.table, TABLES, ValueError)
        if not self.tasks:
            raise ValueError("no tasks given")
        if not self.seeds:
            raise ValueError("no seeds given")
        self.out = Path(self.out)
        keys = [r.key for r in TABLES[self.table]]
        unknown_rows = [k for k in self.rows if k not in keys]
        if unknown_rows:
            raise ValueError(f"the {self.table!r} table has no row(s) {unknown_rows}; its rows: {', '.join(keys)}")
        for label, ckpt in self.given:
            if not (Path(ckpt) / "config.json").is_file():
                raise ValueError(f"given row {label!r}: {ckpt} is not a policy checkpoint (no config.json)")
        unknown = set(self.pretrain) - set(PRETRAIN_SOURCES)
        if unknown:
            raise ValueError(f"unknown pre-training source(s) {sorted(unknown)}; known: {PRETRAIN_SOURCES}")
        needed = {s for row in self.selected for s in row.pretrain}
        missing = sorted(s for s in needed if not self.pretrain.get(s))
        if missing:
            raise ValueError(
                f"the {self.table!r} table pre-trains on {missing} data: pass --pretrain-{missing[0]} DIR (human: "
                "`omega0 human replay --source holosoma --out DIR`; robot: `omega0 sim collect` of tasks that are not "
                "evaluated)")

    @property
    def selected(self) -> tuple[Row, ...]:
        """The table's rows this call runs, in the table's order."""
        return tuple(r for r in TABLES[self.table] if not self.rows or r.key in self.rows)


# ------------------------------------------------------------------------------ steps
def _collect(task: str, root: Path, scale: Scale, workers: int) -> None:
    from omega0.cli import main

    argv = ["sim", "collect", "--task", task, "--episodes", str(scale.episodes), "--seed", str(scale.collect_seed),
            "--out", str(root), "--workers", str(workers), "--action-noise", str(scale.action_noise)]
    if main(argv) != 0:
        raise RuntimeError(f"`omega0 {' '.join(argv)}` failed (see its message above)")


def _latest(run_dir: Path) -> tuple[Path | None, int]:
    """(newest checkpoint, its step), or (None, 0)."""
    from omega0.training.checkpoint import CheckpointError, latest_checkpoint

    try:
        ckpt = latest_checkpoint(run_dir)
    except CheckpointError:
        return None, 0
    return ckpt, int(json.loads((ckpt / "trainer_state.json").read_text())["step"])


def _train(cfg, run_dir: Path) -> Path:
    """Train one run to cfg.steps (resuming its newest checkpoint); that checkpoint."""
    from omega0.training.checkpoint import latest_checkpoint
    from omega0.training.recipes import make_recipe
    from omega0.training.trainer import Trainer

    ckpt, _ = _latest(run_dir)
    res = Trainer(cfg, make_recipe(cfg), run_dir).fit(resume=run_dir if ckpt is not None else None)
    if res.interrupted:
        raise KeyboardInterrupt(f"training of {run_dir} stopped at step {res.step}; run the command again to resume")
    return latest_checkpoint(run_dir)


def _evaluate(checkpoint: Path, tasks: tuple[str, ...], trials: int, seed: int, out: Path, scale: Scale,
              video: bool, workers: int) -> tuple[list, list[dict]]:
    """The trials, and those the safety guard stopped or that crashed ({"task", "trial", "reason"})."""
    from omega0.eval.rollout import RolloutConfig, run_trials

    cfg = RolloutConfig(policy="checkpoint", tasks=tasks, trials=trials, seed=seed, checkpoint=str(checkpoint),
                        out=str(out), max_steps=scale.max_steps, video=video)
    results, extras = run_trials(cfg, progress=False, workers=workers)
    stopped = [{"task": task, "trial": trial, "reason": reason}
               for task, ex in extras.items() for trial, reason in ex["stopped"]]
    return results, stopped


STATUS_FILE = "trial_status.csv"


def read_stopped(path: Path) -> list[dict]:
    """The stopped trials of a trial_status.csv ([] when there is none: an evaluation that predates it)."""
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return [{"task": r["task"], "trial": int(r["trial"]), "reason": r["reason"]}
                for r in csv.DictReader(f) if r.get("status") != "ok"]


# ------------------------------------------------------------------------------ the run
def row_config(bench: Bench, row: Row, roots: list[str], stage: str = "stage3", init_from: str | None = None):
    """The row's TrainConfig: the scale's recipe + the row's switches (`stage2`: its pre-training run
    on its pre-training sources; `init_from`: the Stage-2 checkpoint its Stage 3 starts from)."""
    from omega0.training.config import resolve_config

    s = bench.scale
    steps = s.steps
    if stage == "stage2":
        roots = [d for src in row.pretrain for d in bench.pretrain[src]]
        steps = s.pretrain_steps or s.steps
    overrides = [f"datasets={','.join(roots)}", f"steps={steps}", f"batch_size={s.batch_size}", *s.train,
                 *row.overrides]
    if init_from is not None:
        overrides.append(f"init_from={init_from}")
    if row.policy == "omega0":
        overrides += [*s.omega0, "build_caches=true"]
        vision = _shipped_vision(s.preset)
        if vision and "model.image_encoder=wan" not in row.overrides:
            overrides.append(f"vision_init={vision}")
    return resolve_config(s.preset, stage, overrides)


def _pretrain_run(bench: Bench, row: Row, roots: list[str]):
    """(Stage-2 config, its run directory, the checkpoint its Stage 3 starts from) of a pre-trained row."""
    cfg = row_config(bench, row, roots, stage="stage2")
    run_dir = bench.out / "runs" / config_hash(cfg)
    return cfg, run_dir, run_dir / f"step-{cfg.steps:08d}"


def check_no_task_leakage(pretrain_roots, roots) -> None:
    """The paper keeps its evaluation tasks out of the pre-training pool: no instruction of a
    pre-training robot dataset may be one of the evaluated datasets'."""
    from omega0.data.format import DatasetMeta

    evaluated = {t for r in roots for t in DatasetMeta.load(r).tasks}
    for r in pretrain_roots:
        shared = sorted(evaluated & set(DatasetMeta.load(r).tasks))
        if shared:
            raise ValueError(f"{r}: pre-training data holds evaluated instructions {shared[:3]}; the paper excludes "
                             "the evaluation tasks from the Stage-2 pool")


def _shipped_vision(preset: str) -> str | None:
    if preset != "sim":
        return None
    from omega0.sim.assets import shipped_vision_dir

    d = shipped_vision_dir()
    return str(d) if d.is_dir() else None


def config_hash(cfg, instructions=None) -> str:
    """Of the resolved training and model configs: rows that build the same run share it. Given the
    data's `instructions`, an ω-0 row's view mode counts only by the view it picks for each (on
    tasks where Omni picks the ego view, ω-0 Omni trains and acts as ω-0 Ego does)."""
    d = cfg.to_dict()
    d.pop("model_overrides")
    if cfg.policy == "omega0":
        from omega0.training.recipes import model_config

        mc = model_config(cfg)
        d["model_config"] = mc.to_dict()
        if instructions is not None:
            for name in ("view_mode", "task_views", "default_view"):
                d["model_config"].pop(name)
            d["views"] = {i: mc.view_for_task(i) for i in sorted(instructions)}
    else:
        from omega0.training.baselines import baseline_model_config

        d["model_config"] = baseline_model_config(cfg).to_dict()
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:12]


def run_bench(bench: Bench) -> dict:
    """Run (or resume) every row of the table; returns the table as a dict (also written)."""
    from omega0.eval.metrics import TrialResult, score_trials, write_trials_csv
    from omega0.fileio import atomic_write_json

    collect = bench.collect or _collect
    train = bench.train or _train
    evaluate = bench.evaluate or _evaluate
    out, s = bench.out, bench.scale
    out.mkdir(parents=True, exist_ok=True)
    roots = list(bench.datasets)
    if not roots:
        for task in bench.tasks:
            root = out / "data" / task
            if not (root / "meta" / "info.json").is_file():
                collect(task, root, s, bench.workers)
                bench.done.append(("collect", task))
            roots.append(str(root))
    if bench.pretrain.get("robot"):
        check_no_task_leakage(bench.pretrain["robot"], roots)
    from omega0.data.format import DatasetMeta

    instructions = sorted({t for r in roots for t in DatasetMeta.load(r).tasks})
    rows, first_of, pretrain = [], {}, {}
    for row in bench.selected:
        init = None
        if row.pretrain:
            pretrain[row.key] = _pretrain_run(bench, row, roots)
            init = str(pretrain[row.key][2])
        cfg = row_config(bench, row, roots, init_from=init)
        h = config_hash(cfg, instructions)
        rows.append((row, cfg, h, first_of.setdefault(h, row.key)))
    if bench.train is None and any(_latest(out / "runs" / h)[1] < cfg.steps for _, cfg, h, _ in rows):
        ensure_caches([cfg for row, cfg, h, first in rows if row.policy == "omega0" and first == row.key], roots)
    checkpoints: dict[str, Path] = {}
    evaluated: dict[str, tuple[list, list]] = {}  # a checkpoint's (trials, stops) on a seed, for rows sharing it
    for label, ckpt in bench.given:  # evaluated by the same protocol, never trained here
        key = "given_" + "".join(c if c.isascii() and c.isalnum() else "_" for c in label.lower())
        rows.append((Row(key, f"{label} (given checkpoint)", checkpoint=ckpt), None, f"given:{ckpt}", key))
        checkpoints[f"given:{ckpt}"] = Path(ckpt)
    results_by_row: dict[str, list] = {}
    stops_by_row: dict[str, list[dict]] = {}
    validation: dict[str, dict | None] = {}
    for row, cfg, h, _first in rows:
        if h not in checkpoints:
            run_dir = out / "runs" / h
            ckpt, step = _latest(run_dir)
            if ckpt is None or step < cfg.steps:  # a finished run is reused; a stopped one resumes
                if row.key in pretrain:  # its Stage 2 first (shared by rows that pre-train alike)
                    cfg2, run2, _ = pretrain[row.key]
                    if _latest(run2)[1] < cfg2.steps:
                        train(cfg2, run2)
                        bench.done.append(("pretrain", row.key))
                ckpt = Path(train(cfg, run_dir))
                bench.done.append(("train", row.key))
            checkpoints[h] = ckpt
        ckpt = checkpoints[h]
        validation[row.key] = held_out_validation(ckpt)
        trials, stops = [], []
        for k, seed in enumerate(bench.seeds):
            d = out / "rows" / row.key / f"seed-{seed}"
            marker = d / "done.json"
            want = {"checkpoint": str(ckpt), "tasks": list(bench.tasks), "trials": s.trials, "seed": seed}
            same = json.dumps(want, sort_keys=True)
            if marker.is_file() and json.loads(marker.read_text()) == want:
                from omega0.eval.metrics import read_trials_csv

                res, stopped = read_trials_csv(d / "trials.csv"), read_stopped(d / STATUS_FILE)
            elif same in evaluated:  # the same checkpoint, tasks and seed: a deterministic rollout's same trials
                res, stopped = evaluated[same]
            else:
                d.mkdir(parents=True, exist_ok=True)
                res = evaluate(ckpt, bench.tasks, s.trials, seed, d, s, bench.video and k == 0, bench.workers)
                res, stopped = res if isinstance(res, tuple) else (res, [])  # (trials, stops) or the trials
                write_trials_csv(d / "trials.csv", res)
                from omega0.eval.rollout import write_trial_status

                write_trial_status(d / STATUS_FILE, res, stopped)
                atomic_write_json(d / "report.json", score_trials(res), indent=2)
                atomic_write_json(marker, want, indent=2)
                bench.done.append(("evaluate", row.key, seed))
            evaluated[same] = (res, stopped)
            trials += [TrialResult(r.task, k * s.trials + r.trial, tuple(r.completed)) for r in res]
            stops += [{"task": x["task"], "trial": k * s.trials + int(x["trial"]), "seed": seed,
                       "reason": x["reason"]} for x in stopped]
        write_trials_csv(out / "rows" / row.key / "trials.csv", trials)
        results_by_row[row.key] = trials
        stops_by_row[row.key] = stops
    table = build_table(bench, rows, results_by_row, validation, stops_by_row)
    write_outputs(bench, table, results_by_row)
    return table


def ensure_caches(configs, roots: list[str]) -> None:
    """Feature caches of every ω-0 row, each holding the views of all rows that read it (an Ego
    and an Omni row share their encoders' caches; `build_caches` alone would build the first
    row's views only)."""
    from omega0.training.cache import CacheError, FeatureCache, build_cache, policy_cache_spec
    from omega0.training.data import FINGERPRINT_TO_CACHE, merged_norm_stats
    from omega0.training.recipes import build_policy, resolve_views

    norm = merged_norm_stats(roots)
    need: dict[tuple[str, str], tuple[object, set]] = {}
    for cfg in configs:
        # the encoders are frozen and built alike with or without a Stage-2 start (which may not exist yet)
        policy = build_policy(replace(cfg, init_from=None), norm)
        views = resolve_views(cfg, policy.config)[0]
        for k, fp in policy.encoder_fingerprints().items():
            entry = need.setdefault((FINGERPRINT_TO_CACHE[k], fp), (policy, set()))
            entry[1].update(views)
    for (name, fp), (policy, views) in need.items():
        for root in roots:
            try:
                have = FeatureCache(root, name, fp, policy.config.future_frames).views
            except CacheError:
                have = None
            if have is not None and (name == "t5" or views <= set(have)):
                continue
            log.info("%s: building the '%s' cache for views %s", root, name, sorted(views))
            build_cache(root, policy_cache_spec(policy, name, tuple(sorted(views))), overwrite=True, progress=False)


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The binomial 95 % (Wilson score) interval of a success rate, in percent."""
    if n == 0:
        return (0.0, 100.0)
    p = successes / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (100.0 * max(0.0, mid - half), 100.0 * min(1.0, mid + half))


# The held-out metrics a row's table shows, of its checkpoint's last validation: the sampled chunk
# (every policy, as it acts) and ω-0's x0 at high noise (the part only the observation can give).
# (key, column header, what the table's footnote says it is)
VALIDATION_COLUMNS = (
    ("action_mse", "held-out chunk MSE", "the sampled chunk's MSE as the policy acts"),
    ("x0_high_noise", "held-out x0, t ≥ 900", "ω-0's x0 error at diffusion time t ≥ 900 of 1000"),
)


def held_out_validation(checkpoint: Path) -> dict | None:
    """The validation metrics the trainer stored with `checkpoint` (None for a checkpoint without
    trainer state, e.g. a given row's exported policy)."""
    state = Path(checkpoint) / "trainer_state.json"
    if not state.is_file():
        return None
    val = json.loads(state.read_text()).get("val")
    return {k: float(v) for k, v in val.items()} if val else None


def build_table(bench: Bench, rows, results_by_row, validation=None, stops_by_row=None) -> dict:
    """validation: row key -> its checkpoint's held-out metrics (held_out_validation), or None;
    stops_by_row: row key -> its stopped trials ({"task", "trial", "seed", "reason"})."""
    from omega0.eval.metrics import score_trials

    out_rows = []
    for row, _cfg, h, first in rows:
        res = results_by_row[row.key]
        rep = score_trials(res)
        n, k = len(res), sum(r.success for r in res)
        out_rows.append({
            "key": row.key, "label": row.label, "run": h, "checkpoint": row.checkpoint,
            "same_model_as": None if first == row.key else first,
            "success_rate": rep["overall"]["success_rate"], "sr_ci95": wilson(k, n), "trials": n,
            "score": rep["overall"]["score"], "score_max": rep["overall"]["score_max"],
            "progress": rep["overall"]["progress"], "tasks": rep["tasks"], "paper": row.paper,
            "val": (validation or {}).get(row.key),
            "stopped": len((stops_by_row or {}).get(row.key, [])),
            "stopped_trials": list((stops_by_row or {}).get(row.key, [])),
        })
    return {"table": bench.table, "tasks": list(bench.tasks), "seeds": list(bench.seeds),
            "scale": dataclasses.asdict(bench.scale), "rows": out_rows}


def markdown(table: dict) -> str:
    """The paper's layout: one row per variant, SR / score / progress, the best of each in bold;
    then the held-out validation metrics any row has (lower is better, the best in bold)."""
    rows = table["rows"]
    best = {m: max(r[m] for r in rows) for m in ("success_rate", "score", "progress")}
    val_cols = [c for c in VALIDATION_COLUMNS if any(c[0] in (r.get("val") or {}) for r in rows)]
    best_val = {k: min(r["val"][k] for r in rows if k in (r.get("val") or {})) for k, _, _ in val_cols}

    def cell(r, m, fmt):
        text = format(r[m], fmt)
        return f"**{text}**" if r[m] == best[m] else text

    def val_cell(r, k):
        v = (r.get("val") or {}).get(k)
        if v is None:
            return "–"
        return f"**{v:.3f}**" if v == best_val[k] else f"{v:.3f}"

    any_stops = any(r.get("stopped") for r in rows)
    lines = [f"| variant | SR (%) [95 % CI] | score (of {rows[0]['score_max']}) | progress (%) "
             + "".join(f"| {name} " for _, name, _ in val_cols) + ("| stopped " if any_stops else "")
             + "| paper: SR / score (of 41) / progress |",
             "|---|---:|---:|---:|" + "---:|" * len(val_cols) + ("---:|" if any_stops else "") + "---:|"]
    for r in rows:
        lo, hi = r["sr_ci95"]
        label = r["label"] + (f" (same model as {r['same_model_as']})" if r["same_model_as"] else "")
        stop_cell = ""
        if any_stops:
            label += " ⚠ stopped trials" if r.get("stopped") else ""
            stop_cell = f"| **{r['stopped']} of {r['trials']}** " if r.get("stopped") else "| 0 "
        paper = " / ".join(f"{v:g}" for v in r["paper"]) if r["paper"] else "–"
        lines.append(f"| {label} | {cell(r, 'success_rate', '.1f')} [{lo:.0f}–{hi:.0f}] | {cell(r, 'score', '.2f')} "
                     f"| {cell(r, 'progress', '.1f')} " + "".join(f"| {val_cell(r, k)} " for k, _, _ in val_cols)
                     + stop_cell + f"| {paper} |")
    s = table["scale"]
    lines += ["", f"Tasks: {', '.join(table['tasks'])}; {s['trials']} trials per task and seed, seeds "
                  f"{', '.join(map(str, table['seeds']))}; preset {s['preset']}, {s['steps']} training steps at "
                  f"batch {s['batch_size']}"
                  + (f" (Stage 2: {s.get('pretrain_steps') or s['steps']} steps)"
                     if table.get("table") == "data" else "")
                  + ". Best of each column in bold; rows sharing a model share its numbers."]
    if val_cols:
        lines += ["", "Held-out columns: the trainer's last validation of the row's checkpoint on the datasets' "
                      "held-out episodes (normalized action units, lower is better): "
                  + "; ".join(what for _, _, what in val_cols) + "."]
    if any_stops:
        lines += ["", "⚠ Rows marked \"stopped trials\" had trials that the runtime's safety guard stopped or that "
                      "crashed (e.g. non-finite actions from a checkpoint with NaN weights): those trials count as "
                      "failures above but do not measure the policy's skill; see each seed's trial_status.csv."]
        for r in rows:
            for x in r.get("stopped_trials") or []:
                lines.append(f"- {r['label']}: {x['task']} trial {x['trial']} (seed {x['seed']}): {x['reason']}")
    given = [r for r in rows if r.get("checkpoint")]
    if given:
        lines += ["", "Rows marked (given checkpoint) were evaluated as they are: trained elsewhere, by another recipe "
                      "(" + "; ".join(f"{r['label']}: {r['checkpoint']}" for r in given)
                  + ")."]
    return "\n".join(lines) + "\n"


def write_outputs(bench: Bench, table: dict, results_by_row) -> None:
    from omega0.fileio import atomic_write, atomic_write_json, atomic_write_text

    out = bench.out
    atomic_write_json(out / f"{bench.table}.json", table, indent=2)
    atomic_write_text(out / f"{bench.table}.md", markdown(table))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("row", "task", "trial", "stage", "completed"))
    for key, res in results_by_row.items():
        for r in res:
            for stage, v in enumerate(r.completed, start=1):
                w.writerow((key, r.task, r.trial, stage, int(v)))
    atomic_write_text(out / f"{bench.table}_trials.csv", buf.getvalue())
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, tasks = table["rows"], table["tasks"]
    for metric, label in (("success_rate", "Success rate (%)"), ("score", "Score (stages done)"),
                          ("progress", "Task progress (%)")):
        fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(tasks) * len(rows) / 3 + 2), 3.6), dpi=100)
        width = 0.8 / len(rows)
        for j, r in enumerate(rows):
            vals = [r["tasks"][t][metric] for t in tasks]
            ax.bar([i + (j - (len(rows) - 1) / 2) * width for i in range(len(tasks))], vals, width, label=r["label"])
        ax.set_xticks(range(len(tasks)), tasks, rotation=20, ha="right", fontsize=8)
        ax.set_ylabel(label)
        ax.legend(fontsize=7, ncol=2)
        ax.set_title(f"{bench.table}: {label}", fontsize=9)
        fig.tight_layout()
        atomic_write(out / "plots" / f"{bench.table}_{metric}.png", partial(fig.savefig, format="png"))
        plt.close(fig)


# ------------------------------------------------------------------------------ command line
def register(subparsers, name: str, help_text: str) -> None:
    from omega0.cli_support import add_group

    _, sub = add_group(subparsers, name, help_text)
    p = sub.add_parser("paper", help="train and evaluate every row of one of the paper's tables",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--table", required=True, choices=sorted(TABLES))
    p.add_argument("--tasks", default="all", help="comma-separated task names, or 'all' (default)")
    p.add_argument("--trials", type=int, default=None, help="trials per task and seed (default: the scale's)")
    p.add_argument("--seeds", default="0", help="comma-separated evaluation seeds (trial i of seed s: layout s+i)")
    p.add_argument("--scale", default="quick", choices=sorted(SCALES))
    p.add_argument("--rows", default="", metavar="KEY,...",
                   help="only these rows (default: all); calls with other rows and the same --out share its data "
                        "and runs, so a table can be split over processes or machines")
    p.add_argument("--steps", type=int, default=None, help="training steps (default: the scale's)")
    p.add_argument("--pretrain-steps", type=int, default=None,
                   help="data table: Stage-2 steps of the pre-trained rows (default: --steps)")
    p.add_argument("--dataset", action="append", default=[], metavar="DIR",
                   help="train on these datasets instead of collecting demonstrations (repeatable)")
    p.add_argument("--pretrain-human", action="append", default=[], metavar="DIR",
                   help="data table: Stage-2 human-motion data (`omega0 human replay --out DIR`; repeatable)")
    p.add_argument("--pretrain-robot", action="append", default=[], metavar="DIR",
                   help="data table: Stage-2 robot data of tasks that are not evaluated (repeatable)")
    p.add_argument("--given-row", action="append", default=[], metavar="LABEL=DIR",
                   help="also evaluate this trained checkpoint by the table's protocol, as a row of its own "
                        "(not trained by the table's recipe; repeatable)")
    p.add_argument("--max-steps", type=int, default=None, help="cap on control steps per trial")
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--workers", type=int, default=1, help="processes for collection and rollouts")
    p.add_argument("--allow-stops", action="store_true",
                   help="exit 0 even when trials were stopped by the safety guard or crashed (default: exit 1)")
    p.add_argument("--out", required=True, help="output directory (reused: a second run continues the first)")
    p.set_defaults(func=_main)


def _tasks(spec: str) -> tuple[str, ...]:
    from omega0.registry import unknown_name
    from omega0.sim.tasks import TASKS

    names = sorted(TASKS) if spec.strip() == "all" else [t.strip() for t in spec.split(",") if t.strip()]
    for t in names:
        if t not in TASKS:
            raise unknown_name("task", t, TASKS)
    return tuple(names)


def _main(args) -> int:
    from omega0.cli_support import UsageError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        seeds = tuple(int(x) for x in args.seeds.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--seeds must be comma-separated integers, got {args.seeds!r}") from None
    scale = SCALES[args.scale]
    for name in ("trials", "steps", "pretrain_steps", "max_steps"):
        v = getattr(args, name)
        if v is not None:
            if v < 1:
                raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {v}")
            scale = replace(scale, **{name: v})
    rows = tuple(k.strip() for k in args.rows.split(",") if k.strip())
    given = []
    for spec in args.given_row:
        label, sep, ckpt = spec.partition("=")
        if not sep or not label.strip() or not ckpt.strip():
            raise UsageError(f"--given-row must be LABEL=DIR, got {spec!r}")
        given.append((label.strip(), ckpt.strip()))
    bench = Bench(table=args.table, tasks=_tasks(args.tasks), out=Path(args.out), scale=scale, seeds=seeds, rows=rows,
                  given=tuple(given),
                  datasets=tuple(args.dataset), video=not args.no_video, workers=max(1, args.workers),
                  pretrain={k: tuple(v) for k, v in (("human", args.pretrain_human), ("robot", args.pretrain_robot))
                            if v})
    table = run_bench(bench)
    print(markdown(table))
    stopped = [(r["label"], r["stopped"], r["trials"]) for r in table["rows"] if r.get("stopped")]
    if stopped:
        print(f"omega0 bench paper: trials stopped, not failed, in {len(stopped)} row(s): "
              + "; ".join(f"{label}: {n} of {total}" for label, n, total in stopped)
              + f"; these do not measure the policy's skill (see {bench.out}/{bench.table}.md and the rows' "
              "trial_status.csv)" + ("" if args.allow_stops else "; exiting 1 (--allow-stops to accept)"),
              file=sys.stderr)
        if not args.allow_stops:
            return 1
    return 0
