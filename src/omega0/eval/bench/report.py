"""A table's numbers and files: Wilson intervals, the held-out validation columns, the markdown table, the
trials CSV and the per-task plots."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from functools import partial
from pathlib import Path

from omega0.eval.bench.tables import Bench
from omega0.eval.metrics import score_trials
from omega0.fileio import atomic_write, atomic_write_json, atomic_write_text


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
    lines += _notes(table, val_cols, any_stops)
    return "\n".join(lines) + "\n"


def _notes(table: dict, val_cols, any_stops: bool) -> list[str]:
    """The lines under the table: its protocol, the held-out columns, stopped trials, given rows."""
    rows = table["rows"]
    lines: list[str] = []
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
    return lines


def write_outputs(bench: Bench, table: dict, results_by_row) -> None:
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
    _plots(bench, table)


def _plots(bench: Bench, table: dict) -> None:
    """plots/<table>_<metric>.png: per-task bars, one per row."""
    import matplotlib  # lazy: matplotlib is only needed once a table is written

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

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
        atomic_write(bench.out / "plots" / f"{bench.table}_{metric}.png", partial(fig.savefig, format="png"))
        plt.close(fig)
