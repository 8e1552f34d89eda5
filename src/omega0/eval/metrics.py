"""The paper's evaluation metrics: success rate, subtask score and task progress.

For a task of n ordered stages and one trial's 0/1 marks:

- success  = every stage done;
- score    = number of stages done, wherever they fall (not a prefix: an early
             mistake does not cost the credit of later stages);
- progress = m / n, with m the number of stages done before the first failure
             (1.0 when every stage is done).

Per task the report gives the success rate (%), the mean score and the mean
progress (%). Overall, the score is the sum over tasks of the mean score, out of
the sum of stage counts (the paper's "maximum 41"); the success rate and progress
are means over tasks.

Per-trial results travel as a long CSV with the header ``task,trial,stage,completed``
(one row per trial and stage, stages numbered from 1). Simulator rollouts write it
and real-robot annotations use it alike.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from omega0.fileio import atomic_write_text

CSV_HEADER = ("task", "trial", "stage", "completed")
MAX_STAGES = 100  # far above any task's stage count: a larger stage number is a typo
MAX_ERRORS = 20  # problems listed one per line; the rest are counted


class TrialsFileError(ValueError):
    """A per-trial CSV that does not follow the format; the message names the line."""


@dataclass(frozen=True)
class TrialResult:
    """One trial of one task: the 0/1 mark of each ordered stage."""

    task: str
    trial: int
    completed: tuple[int, ...]

    def __post_init__(self) -> None:
        if not self.completed:
            raise ValueError(f"task {self.task!r} trial {self.trial}: no stages")
        bad = [v for v in self.completed if v not in (0, 1)]
        if bad:
            raise ValueError(f"task {self.task!r} trial {self.trial}: stage marks must be 0 or 1, got {bad}")

    @property
    def success(self) -> bool:
        return all(self.completed)

    @property
    def score(self) -> int:
        return sum(self.completed)

    @property
    def progress(self) -> float:
        n = len(self.completed)
        m = next((i for i, v in enumerate(self.completed) if not v), n)
        return m / n


def score_trials(results: Iterable[TrialResult]) -> dict:
    """Aggregate trials into the report's JSON shape (percentages in [0, 100])."""
    by_task: dict[str, list[TrialResult]] = {}
    for r in results:
        by_task.setdefault(r.task, []).append(r)
    if not by_task:
        raise ValueError("no trials to score")
    tasks = {}
    for name, trials in by_task.items():
        n_stages = {len(t.completed) for t in trials}
        if len(n_stages) != 1:
            raise ValueError(f"task {name!r}: trials have different stage counts {sorted(n_stages)}")
        k = len(trials)
        tasks[name] = {
            "trials": k,
            "stages": n_stages.pop(),
            "success_rate": 100.0 * sum(t.success for t in trials) / k,
            "score": sum(t.score for t in trials) / k,
            "progress": 100.0 * sum(t.progress for t in trials) / k,
        }
    n = len(tasks)
    overall = {
        "success_rate": sum(t["success_rate"] for t in tasks.values()) / n,
        "score": sum(t["score"] for t in tasks.values()),
        "score_max": sum(t["stages"] for t in tasks.values()),
        "progress": sum(t["progress"] for t in tasks.values()) / n,
    }
    return {"tasks": tasks, "overall": overall}


def write_trials_csv(path: str | Path, results: Sequence[TrialResult]) -> None:
    """Write the long per-trial CSV atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEADER)
    for r in results:
        for stage, v in enumerate(r.completed, start=1):
            w.writerow((r.task, r.trial, stage, int(v)))
    atomic_write_text(path, buf.getvalue())


def read_trials_csv(path: str | Path) -> list[TrialResult]:
    """Read and validate a per-trial CSV.

    Every problem is collected and raised together as a `TrialsFileError`: a bad row is
    named by its line number, a missing stage by task, trial and stage.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise TrialsFileError(f"{path}: cannot read: {exc}") from exc
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        raise TrialsFileError(f"{path}: empty file; expected the header {','.join(CSV_HEADER)}")
    header = tuple(c.strip() for c in rows[0])
    if header != CSV_HEADER:
        raise TrialsFileError(f"{path}:1: header is {','.join(header)!r}; expected {','.join(CSV_HEADER)!r}")

    errors: list[str] = []
    marks: dict[tuple[str, int], dict[int, int]] = {}
    for lineno, row in enumerate(rows[1:], start=2):
        problem = _read_row(row, marks)
        if problem:
            errors.append(f"{path}:{lineno}: {problem}")
    results = _complete_trials(path, marks, errors)
    if errors:
        more = len(errors) - MAX_ERRORS
        raise TrialsFileError("\n".join(errors[:MAX_ERRORS] + ([f"... and {more} more problems"] if more > 0 else [])))
    if not results:
        raise TrialsFileError(f"{path}: no trial rows")
    return results


def _read_row(row: list[str], marks: dict[tuple[str, int], dict[int, int]]) -> str | None:
    """Record one CSV row's mark in `marks` ({(task, trial): {stage: 0/1}}); what is wrong with it, if anything."""
    if not row or all(not c.strip() for c in row):
        return None
    if len(row) != 4:
        return f"expected 4 fields, got {len(row)}: {row}"
    task, trial_s, stage_s, value_s = (c.strip() for c in row)
    if not task:
        return "empty task name"
    try:
        trial, stage = int(trial_s), int(stage_s)
    except ValueError:
        return f"trial and stage must be integers, got {trial_s!r}, {stage_s!r}"
    if not 1 <= stage <= MAX_STAGES:
        return f"stage must be in [1, {MAX_STAGES}] (stages are numbered from 1), got {stage}"
    if value_s not in ("0", "1"):
        return f"completed must be 0 or 1, got {value_s!r}"
    stages = marks.setdefault((task, trial), {})
    if stage in stages:
        return f"duplicate row for task {task!r} trial {trial} stage {stage}"
    stages[stage] = int(value_s)
    return None


def _complete_trials(path: Path, marks: dict[tuple[str, int], dict[int, int]], errors: list[str]) -> list[TrialResult]:
    """The trials that mark every stage of their task (its most stages in any trial); the others into `errors`."""
    n_stages: dict[str, int] = {}
    for (task, _), stages in marks.items():
        n_stages[task] = max(n_stages.get(task, 0), max(stages))
    results = []
    for (task, trial), stages in sorted(marks.items()):
        missing = [s for s in range(1, n_stages[task] + 1) if s not in stages]
        if missing:
            plural = "s" if len(missing) > 1 else ""
            errors.append(f"{path}: task {task!r} trial {trial} is missing stage{plural} {_ranges(missing)} "
                          f"(of {n_stages[task]})")
        else:
            results.append(TrialResult(task, trial, tuple(stages[s] for s in range(1, n_stages[task] + 1))))
    return results


def _ranges(numbers: list[int]) -> str:
    """[1, 2, 3, 5] -> '1-3, 5' (sorted input)."""
    spans: list[list[int]] = []
    for n in numbers:
        if spans and n == spans[-1][1] + 1:
            spans[-1][1] = n
        else:
            spans.append([n, n])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in spans)


def format_table(report: dict) -> str:
    """The report as a plain-text table (the same numbers as the JSON)."""
    lines = [f"{'task':<36} {'trials':>6} {'stages':>6} {'success %':>9} {'score':>7} {'progress %':>10}"]
    for name, t in report["tasks"].items():
        lines.append(
            f"{name:<36} {t['trials']:>6} {t['stages']:>6} {t['success_rate']:>9.1f} "
            f"{t['score']:>7.2f} {t['progress']:>10.1f}"
        )
    o = report["overall"]
    lines.append(
        f"{'overall':<36} {'':>6} {o['score_max']:>6} {o['success_rate']:>9.1f} "
        f"{o['score']:>7.2f} {o['progress']:>10.1f}"
    )
    lines.append(f"(overall score out of {o['score_max']}: the sum of the tasks' stage counts)")
    return "\n".join(lines)
