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

from omega0.eval.bench.report import build_table, held_out_validation, markdown, wilson, write_outputs
from omega0.eval.bench.run import run_bench
from omega0.eval.bench.steps import config_hash, row_config
from omega0.eval.bench.tables import PRETRAIN_SOURCES, SCALES, TABLES, Bench, Row, Scale

__all__ = ["PRETRAIN_SOURCES", "SCALES", "TABLES", "Bench", "Row", "Scale", "build_table", "config_hash",
           "held_out_validation", "markdown", "row_config", "run_bench", "wilson", "write_outputs"]
