"""The paper's tables (their rows and the paper's numbers), the scales they run at, and one call's settings."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from omega0.registry import unknown_name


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
