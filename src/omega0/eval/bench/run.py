"""One table's run: its data, one training run per distinct configuration, every row's trials, the table.

    run_bench(bench)
      ├─ _datasets           the given datasets, or each task's demonstrations (collected once)
      ├─ _plan_rows          each row's config and run hash (rows that build the same run share it)
      ├─ ensure_caches       the ω-0 rows' feature caches, before the first training that needs them
      ├─ _checkpoint         train a row's run (its Stage 2 first), or reuse / resume it
      ├─ _evaluate_row       every seed's trials (a finished evaluation is read back, never redone)
      └─ build_table, write_outputs
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from omega0.data.format import DatasetMeta
from omega0.eval.bench import steps
from omega0.eval.bench.report import build_table, held_out_validation, write_outputs
from omega0.eval.bench.steps import STATUS_FILE, check_no_task_leakage, config_hash, read_stopped, row_config
from omega0.eval.bench.tables import Bench, Row
from omega0.eval.metrics import TrialResult, read_trials_csv, score_trials, write_trials_csv
from omega0.eval.rollout import write_trial_status
from omega0.fileio import atomic_write_json


@dataclass
class _Results:
    """What the rows' evaluations gave, by row key."""

    trials: dict[str, list] = field(default_factory=dict)
    stops: dict[str, list[dict]] = field(default_factory=dict)
    validation: dict[str, dict | None] = field(default_factory=dict)
    checkpoints: dict[str, Path] = field(default_factory=dict)  # run hash -> its checkpoint
    # (checkpoint, tasks, trials, seed) as JSON -> (trials, stops): rows sharing a checkpoint share its trials
    evaluated: dict[str, tuple[list, list]] = field(default_factory=dict)


def run_bench(bench: Bench) -> dict:
    """Run (or resume) every row of the table; returns the table as a dict (also written)."""
    bench.out.mkdir(parents=True, exist_ok=True)
    roots = _datasets(bench)
    if bench.pretrain.get("robot"):
        check_no_task_leakage(bench.pretrain["robot"], roots)
    rows, pretrain = _plan_rows(bench, roots)
    if bench.train is None and any(steps.latest(bench.out / "runs" / h)[1] < cfg.steps for _, cfg, h, _ in rows):
        steps.ensure_caches([cfg for row, cfg, h, first in rows if row.policy == "omega0" and first == row.key],
                            roots)
    results = _Results()
    rows += _given_rows(bench, results)
    for row, cfg, h, _first in rows:
        if h not in results.checkpoints:
            results.checkpoints[h] = _checkpoint(bench, row, cfg, h, pretrain)
        ckpt = results.checkpoints[h]
        results.validation[row.key] = held_out_validation(ckpt)
        _evaluate_row(bench, row, ckpt, results)
    table = build_table(bench, rows, results.trials, results.validation, results.stops)
    write_outputs(bench, table, results.trials)
    return table


def _datasets(bench: Bench) -> list[str]:
    """The given datasets, or the scale's demonstrations of each task (collected when not there yet)."""
    if bench.datasets:
        return list(bench.datasets)
    collect = bench.collect or steps.collect_task
    roots = []
    for task in bench.tasks:
        root = bench.out / "data" / task
        if not (root / "meta" / "info.json").is_file():
            collect(task, root, bench.scale, bench.workers)
            bench.done.append(("collect", task))
        roots.append(str(root))
    return roots


def _plan_rows(bench: Bench, roots: list[str]) -> tuple[list[tuple], dict]:
    """[(row, its TrainConfig, its run hash, the first row with that hash)], and the pre-trained rows'
    (Stage-2 config, run directory, Stage-3 start) by row key."""
    instructions = sorted({t for r in roots for t in DatasetMeta.load(r).tasks})
    rows, first_of, pretrain = [], {}, {}
    for row in bench.selected:
        init = None
        if row.pretrain:
            pretrain[row.key] = steps.pretrain_run(bench, row, roots)
            init = str(pretrain[row.key][2])
        cfg = row_config(bench, row, roots, init_from=init)
        h = config_hash(cfg, instructions)
        rows.append((row, cfg, h, first_of.setdefault(h, row.key)))
    return rows, pretrain


def _given_rows(bench: Bench, results: _Results) -> list[tuple]:
    """Rows of given checkpoints: evaluated by the same protocol, never trained here."""
    rows = []
    for label, ckpt in bench.given:
        key = "given_" + "".join(c if c.isascii() and c.isalnum() else "_" for c in label.lower())
        rows.append((Row(key, f"{label} (given checkpoint)", checkpoint=ckpt), None, f"given:{ckpt}", key))
        results.checkpoints[f"given:{ckpt}"] = Path(ckpt)
    return rows


def _checkpoint(bench: Bench, row: Row, cfg, h: str, pretrain: dict) -> Path:
    """The row's trained checkpoint: a finished run is reused, a stopped one resumes, a new one trains
    (its Stage 2 first, shared by rows that pre-train alike)."""
    train = bench.train or steps.train_run
    run_dir = bench.out / "runs" / h
    ckpt, step = steps.latest(run_dir)
    if ckpt is not None and step >= cfg.steps:
        return ckpt
    if row.key in pretrain:
        cfg2, run2, _ = pretrain[row.key]
        if steps.latest(run2)[1] < cfg2.steps:
            train(cfg2, run2)
            bench.done.append(("pretrain", row.key))
    ckpt = Path(train(cfg, run_dir))
    bench.done.append(("train", row.key))
    return ckpt


def _evaluate_row(bench: Bench, row: Row, ckpt: Path, results: _Results) -> None:
    """Every seed's trials of the row (trial = seed index x trials + i), its stops, its trials.csv."""
    s = bench.scale
    trials, stops = [], []
    for k, seed in enumerate(bench.seeds):
        res, stopped = _evaluate_seed(bench, row, ckpt, k, seed, results.evaluated)
        trials += [TrialResult(r.task, k * s.trials + r.trial, tuple(r.completed)) for r in res]
        stops += [{"task": x["task"], "trial": k * s.trials + int(x["trial"]), "seed": seed,
                   "reason": x["reason"]} for x in stopped]
    write_trials_csv(bench.out / "rows" / row.key / "trials.csv", trials)
    results.trials[row.key] = trials
    results.stops[row.key] = stops


def _evaluate_seed(bench: Bench, row: Row, ckpt: Path, k: int, seed: int, evaluated: dict) -> tuple[list, list]:
    """The trials and stops of one seed: read back when finished, shared when the same checkpoint, tasks
    and seed were evaluated already (a deterministic rollout's same trials), else run and recorded."""
    s = bench.scale
    evaluate = bench.evaluate or steps.evaluate_checkpoint
    d = bench.out / "rows" / row.key / f"seed-{seed}"
    marker = d / "done.json"
    want = {"checkpoint": str(ckpt), "tasks": list(bench.tasks), "trials": s.trials, "seed": seed}
    same = json.dumps(want, sort_keys=True)
    if marker.is_file() and json.loads(marker.read_text()) == want:
        res, stopped = read_trials_csv(d / "trials.csv"), read_stopped(d / STATUS_FILE)
    elif same in evaluated:
        res, stopped = evaluated[same]
    else:
        d.mkdir(parents=True, exist_ok=True)
        res = evaluate(ckpt, bench.tasks, s.trials, seed, d, s, bench.video and k == 0, bench.workers)
        res, stopped = res if isinstance(res, tuple) else (res, [])  # (trials, stops) or the trials
        write_trials_csv(d / "trials.csv", res)
        write_trial_status(d / STATUS_FILE, res, stopped)
        atomic_write_json(d / "report.json", score_trials(res), indent=2)
        atomic_write_json(marker, want, indent=2)
        bench.done.append(("evaluate", row.key, seed))
    evaluated[same] = (res, stopped)
    return res, stopped
