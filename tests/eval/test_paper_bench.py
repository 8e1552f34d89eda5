"""`omega0 bench paper`: toy versions of the main and ablation tables through the same code."""

from __future__ import annotations

import csv
import json

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import pytest

from omega0.eval.bench import SCALES, TABLES, Bench, Scale, config_hash, markdown, row_config, run_bench, wilson

TOY = Scale(preset="tiny", steps=2, batch_size=2, trials=1, max_steps=2, train=("tensorboard=false", "val_batches=1"))


def _synthetic(root):
    from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
    from omega0.data.synth import write_synthetic

    return write_synthetic(root, episodes=3, frames=14, image_size=(32, 32), views=(IMAGE_EGO, IMAGE_EXO), seed=0)


@pytest.mark.slow
def test_main_table_end_to_end_and_resume(tmp_path):
    """Every row trains (2 steps) and runs 1 trial of 2 control steps in the simulator; a second
    call reuses everything."""
    data = _synthetic(tmp_path / "ds")
    out = tmp_path / "bench"
    bench = Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),))
    table = run_bench(bench)
    keys = [r.key for r in TABLES["main"]]
    assert [r["key"] for r in table["rows"]] == keys
    # the synthetic instructions all take the ego view under Omni: ω-0 Omni is ω-0 Ego's model and trials
    assert [d[:2] for d in bench.done] == [(a, k) for k in keys[:3] for a in ("train", "evaluate")]
    assert table["rows"][3]["same_model_as"] == "omega0_ego"
    assert {k: v for k, v in table["rows"][3].items() if k not in ("key", "label", "same_model_as", "paper")} == {
        k: v for k, v in table["rows"][2].items() if k not in ("key", "label", "same_model_as", "paper")}
    for key in keys:
        if key != "omega0_omni":
            assert (out / "rows" / key / "seed-0" / "videos" / "pick_and_place.mp4").stat().st_size > 1000
        assert (out / "rows" / key / "trials.csv").is_file()
    md = (out / "main.md").read_text()
    assert all(r.label in md for r in TABLES["main"]) and "**" in md and "79.1 / 35.8 / 88.7" in md
    with open(out / "main_trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["row"] for r in rows} == set(keys) and len(rows) == 4 * 3  # pick_and_place has 3 stages
    assert all((out / "plots" / f"main_{m}.png").stat().st_size > 1000 for m in ("success_rate", "score", "progress"))
    again = Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),))
    assert run_bench(again) == table and again.done == []  # resumed: nothing trained or evaluated twice


@pytest.mark.slow
def test_ablation_table_collects_trains_each_row_and_formats(tmp_path):
    """Data is collected when none is given; every distinct row trains; the table marks the best,
    gives the Wilson interval and the paper's numbers. (Rollouts replaced by fixed outcomes.)"""
    from omega0.eval.metrics import TrialResult

    collected = []

    def collect(task, root, scale, workers):
        collected.append(task)
        _synthetic(root)

    outcome = {"no_rtc": (1, 1, 1), "omega0_ego": (1, 1, 0)}  # one trial per row

    def evaluate(ckpt, tasks, trials, seed, d, scale, video, workers):
        row = d.parent.name
        return [TrialResult(t, i, outcome.get(row, (1, 0, 0))) for t in tasks for i in range(trials)]

    out = tmp_path / "bench"
    bench = Bench("ablation", ("pick_and_place",), out, TOY, collect=collect, evaluate=evaluate, seeds=(0, 5))
    table = run_bench(bench)
    assert collected == ["pick_and_place"]
    # on tiny every switch changes the model, but Omni's: the synthetic instructions take the ego view
    assert sum(d[0] == "train" for d in bench.done) == 6
    assert sum(d[0] == "evaluate" for d in bench.done) == 12  # 6 models x 2 seeds; Omni reuses Ego's trials
    by = {r["key"]: r for r in table["rows"]}
    assert by["no_rtc"]["success_rate"] == 100.0 and by["omega0_ego"]["success_rate"] == 0.0
    assert by["no_rtc"]["trials"] == 2 and by["no_rtc"]["sr_ci95"] == pytest.approx(wilson(2, 2))
    md = markdown(table)
    assert "| w/o RTC | **100.0** [" in md and "| **3.00** |" in md and "71.8 / 33.4 / 84.1" in md
    assert json.loads((out / "ablation.json").read_text())["seeds"] == [0, 5]


@pytest.mark.slow
def test_a_table_split_over_calls_by_rows(tmp_path):
    """--rows runs some rows only; calls with other rows share the out dir, and a call over the
    union reuses both (trained once, evaluated once)."""
    from omega0.eval.metrics import TrialResult

    def evaluate(ckpt, tasks, trials, seed, d, scale, video, workers):
        return [TrialResult(t, i, (1, 0, 0)) for t in tasks for i in range(trials)]

    data, out = _synthetic(tmp_path / "ds"), tmp_path / "bench"
    calls = [Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),), rows=rows, evaluate=evaluate)
             for rows in (("dp",), ("act",), ("act", "dp"))]
    tables = [run_bench(b) for b in calls]
    assert [r["key"] for r in tables[0]["rows"]] == ["dp"] and [r["key"] for r in tables[1]["rows"]] == ["act"]
    assert [d[:2] for d in calls[0].done] == [("train", "dp"), ("evaluate", "dp")]
    assert [r["key"] for r in tables[2]["rows"]] == ["act", "dp"] and calls[2].done == []  # the table's order
    # each row carries its checkpoint's held-out validation; the baselines have no x0-at-high-noise metric
    assert all("action_mse" in r["val"] and "x0_high_noise" not in r["val"] for r in tables[2]["rows"])
    assert "| held-out chunk MSE |" in markdown(tables[2]) and "t ≥ 900" not in markdown(tables[2])
    assert "ACT" in (out / "main.md").read_text() and "ω-0" not in (out / "main.md").read_text()
    with pytest.raises(ValueError, match="no row.*'bc'.*its rows: act, dp, omega0_ego, omega0_omni"):
        Bench("main", ("pick_and_place",), out, TOY, rows=("bc",))
    # a checkpoint trained elsewhere joins the table as a row of its own: evaluated alike, never trained
    import shutil

    ckpt = str(shutil.copytree(out / "runs" / tables[1]["rows"][0]["run"] / "step-00000002", tmp_path / "elsewhere"))
    given = Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),), rows=("act",), evaluate=evaluate,
                  given=(("ω-0 shipped", ckpt),))
    table = run_bench(given)
    assert [r["key"] for r in table["rows"]] == ["act", "given___0_shipped"]
    assert given.done == [("evaluate", "given___0_shipped", 0)]
    assert "ω-0 shipped (given checkpoint)" in markdown(table) and ckpt in markdown(table)
    with pytest.raises(ValueError, match="not a policy checkpoint"):
        Bench("main", ("pick_and_place",), out, TOY, given=(("x", str(tmp_path)),))


def test_rows_that_build_the_same_model_share_it():
    """On `sim` (no VLM prefix) "w/o VLM prefix" is ω-0 Ego itself; on `tiny` it is not."""
    bench = Bench("ablation", ("pick_and_place",), "unused", Scale(preset="sim"))
    rows = {r.key: r for r in TABLES["ablation"]}
    h = {k: config_hash(row_config(bench, r, ["/data"])) for k, r in rows.items()}
    assert h["no_vlm_prefix"] == h["omega0_ego"] and len(set(h.values())) == 6
    # given the data's instructions, Ego and Omni share a model where Omni picks the ego view for all
    ego, omni = (row_config(bench, r, ["/data"]) for r in (rows["omega0_ego"], TABLES["main"][3]))
    apple, drawer = ["pick the apple and place it into the basket"], ["put the apple in the drawer and close it"]
    assert config_hash(ego, apple) == config_hash(omni, apple) and config_hash(ego) != config_hash(omni)
    assert config_hash(ego, apple + drawer) != config_hash(omni, apple + drawer)
    tiny = Bench("ablation", ("pick_and_place",), "unused", TOY)
    assert config_hash(row_config(tiny, rows["no_vlm_prefix"], ["/d"])) != config_hash(
        row_config(tiny, rows["omega0_ego"], ["/d"]))


def test_markdown_shows_held_out_validation_lowest_in_bold():
    def row(key, sr, val):
        return {"key": key, "label": key, "same_model_as": None, "sr_ci95": (0.0, 50.0), "success_rate": sr,
                "score": 0.0, "score_max": 3, "progress": 0.0, "paper": None, "val": val}

    table = {"rows": [row("a", 10.0, {"action_mse": 0.25, "x0_high_noise": 0.5}), row("b", 0.0, {"action_mse": 0.125}),
                      row("given", 0.0, None)],
             "tasks": ["pick_and_place"], "seeds": [0], "scale": {"trials": 1, "preset": "sim", "steps": 2,
                                                                  "batch_size": 2}}
    lines = markdown(table).splitlines()
    assert "| held-out chunk MSE | held-out x0, t ≥ 900 |" in lines[0]
    assert lines[2].endswith("| 0.250 | **0.500** | – |") and lines[3].endswith("| **0.125** | – | – |")
    assert lines[4].endswith("| – | – | – |")


def test_held_out_validation_reads_the_trainer_state(tmp_path):
    from omega0.eval.bench import held_out_validation

    (tmp_path / "trainer_state.json").write_text(json.dumps({"step": 5, "val": {"action_mse": 0.5, "loss": 1}}))
    assert held_out_validation(tmp_path) == {"action_mse": 0.5, "loss": 1.0}
    assert held_out_validation(tmp_path / "exported") is None  # e.g. a shipped policy: no trainer state


def test_full_scale_omega0_rows_sample_at_temperature_zero():
    from omega0.training.recipes import model_config

    bench = Bench("main", ("pick_and_place",), "unused", SCALES["full"])
    ego, act = (row_config(bench, r, ["/data"]) for r in (TABLES["main"][2], TABLES["main"][0]))
    assert model_config(ego).diffusion.sample_noise_scale == 0.0 and ego.steps == 20_000 and act.lr == 1e-3
    assert not any("sample_noise_scale" in key for key, _ in act.model_overrides)


def test_wilson_interval():
    lo, hi = wilson(7, 10)
    assert lo == pytest.approx(39.7, abs=0.1) and hi == pytest.approx(89.2, abs=0.1)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 100.0


@pytest.mark.slow
def test_data_table_pretrains_then_fine_tunes_and_refuses_leakage(tmp_path):
    """The pre-training data table: Stage 3 alone, and Stage 2 on each row's sources then Stage 3
    from its last checkpoint (Stage 2 at its own step count); a robot pre-training set holding an
    evaluated instruction is refused; missing sources are named."""
    from omega0.data.synth import write_synthetic
    from omega0.eval.metrics import TrialResult

    data = _synthetic(tmp_path / "ds")  # instructions 0, 1, 2 of the synthetic list
    human = write_synthetic(tmp_path / "human", episodes=2, frames=14, image_size=(32, 32), seed=1, first_task=3,
                            views=("observation.images.ego", "observation.images.exo"))
    robot = write_synthetic(tmp_path / "robot", episodes=1, frames=14, image_size=(32, 32), seed=2, first_task=3,
                            views=("observation.images.ego", "observation.images.exo"))
    trained = []

    def train(cfg, run_dir):
        from omega0.eval.bench.steps import train_run

        trained.append((cfg.stage, tuple(cfg.datasets), cfg.init_from, cfg.steps))
        return train_run(cfg, run_dir)

    def evaluate(ckpt, tasks, trials, seed, d, scale, video, workers):
        return [TrialResult(t, i, (0, 0, 0)) for t in tasks for i in range(trials)]

    out = tmp_path / "bench"
    toy = Scale(**{**TOY.__dict__, "train": (*TOY.train, "val_episodes=0"),  # the robot set has one episode
                   "pretrain_steps": 3})
    bench = Bench("data", ("pick_and_place",), out, toy, datasets=(str(data),), train=train, evaluate=evaluate,
                  pretrain={"human": (str(human),), "robot": (str(robot),)})
    table = run_bench(bench)
    assert [r["key"] for r in table["rows"]] == ["scratch", "pretrain_human", "pretrain_human_robot"]
    stage2 = [t for t in trained if t[0] == "stage2"]
    assert [t[1] for t in stage2] == [(str(human),), (str(human), str(robot))]
    stage3 = [t for t in trained if t[0] == "stage3"]
    assert stage3[0][2] is None and all(t[2] and t[2].endswith("step-00000003") for t in stage3[1:])
    assert {t[3] for t in stage2} == {3} and {t[3] for t in stage3} == {2}
    assert [d[0] for d in bench.done if d[0] != "evaluate"] == ["train", "pretrain", "train", "pretrain", "train"]
    assert "80.4 / 36.9 / 89.7" in (out / "data.md").read_text()
    assert "2 training steps at batch 2 (Stage 2: 3 steps)" in (out / "data.md").read_text()
    with pytest.raises(ValueError, match="excludes the evaluation tasks"):
        run_bench(Bench("data", ("pick_and_place",), tmp_path / "b2", TOY, datasets=(str(data),), evaluate=evaluate,
                        pretrain={"human": (str(human),), "robot": (str(data),)}))
    with pytest.raises(ValueError, match="--pretrain-robot"):
        Bench("data", ("pick_and_place",), tmp_path / "b3", TOY, pretrain={"human": (str(human),)})


def _stopping_evaluate(stop_calls=(0,)):
    """A toy evaluation whose n-th call (in `stop_calls`) has trial 0 stopped by the safety guard."""
    from omega0.eval.metrics import TrialResult

    calls = []

    def evaluate(ckpt, tasks, trials, seed, d, scale, video, workers):
        n = len(calls)
        calls.append(ckpt)
        res = [TrialResult(t, i, (1, 0, 0)) for t in tasks for i in range(trials)]
        stops = [{"task": tasks[0], "trial": 0, "reason": "SafetyStop: 10 invalid chunks in a row (non-finite)"}]
        return res, (stops if n in stop_calls else [])

    return evaluate, calls


@pytest.mark.slow
def test_stopped_trials_are_carried_into_the_table_and_survive_a_resume(tmp_path):
    """Issue 31: a row whose trials were stopped (safety guard, crash) says so in its table: a
    "stopped" column, a marked label, the trials listed under the table and in the JSON; the seed's
    trial_status.csv keeps them, so a resumed call shows the same."""
    data, out = _synthetic(tmp_path / "ds"), tmp_path / "bench"
    evaluate, calls = _stopping_evaluate()
    bench = Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),), rows=("act", "dp"), evaluate=evaluate,
                  seeds=(0, 3))
    table = run_bench(bench)
    act, dp = table["rows"]
    assert act["stopped"] == 1 and dp["stopped"] == 0 and dp["stopped_trials"] == []
    assert act["stopped_trials"] == [{"task": "pick_and_place", "trial": 0, "seed": 0,
                                      "reason": "SafetyStop: 10 invalid chunks in a row (non-finite)"}]
    md = markdown(table)
    assert "| stopped |" in md and "ACT ⚠ stopped trials" in md and "**1 of 2**" in md
    assert "- ACT: pick_and_place trial 0 (seed 0): SafetyStop" in md and "DP ⚠" not in md
    with open(out / "rows" / "act" / "seed-0" / "trial_status.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["stopped"]
    with open(out / "rows" / "dp" / "seed-3" / "trial_status.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["ok"]
    assert json.loads((out / "main.json").read_text())["rows"][0]["stopped"] == 1
    again = Bench("main", ("pick_and_place",), out, TOY, datasets=(str(data),), rows=("act", "dp"), seeds=(0, 3),
                  evaluate=evaluate)
    assert run_bench(again) == table and again.done == [] and len(calls) == 4
    # a table without stops has no such column
    clean = {**table, "rows": [dp]}
    assert "stopped" not in markdown(clean) and "⚠" not in markdown(clean)


@pytest.mark.slow
def test_bench_paper_exits_1_on_stopped_trials_unless_allowed(tmp_path, monkeypatch, capsys):
    from omega0.cli import main
    from omega0.eval.bench import steps

    def train(cfg, run_dir):
        ckpt = run_dir / f"step-{cfg.steps:08d}"
        ckpt.mkdir(parents=True, exist_ok=True)
        return ckpt

    evaluate, calls = _stopping_evaluate()
    monkeypatch.setattr(steps, "train_run", train)
    monkeypatch.setattr(steps, "evaluate_checkpoint", evaluate)
    monkeypatch.setattr(steps, "ensure_caches", lambda configs, roots: None)
    data, out = _synthetic(tmp_path / "ds"), tmp_path / "bench"
    argv = ["bench", "paper", "--table", "main", "--rows", "act,dp", "--tasks", "pick_and_place", "--dataset",
            str(data), "--trials", "1", "--steps", "2", "--no-video", "--out", str(out)]
    assert main(argv) == 1
    text = capsys.readouterr()
    assert "ACT ⚠ stopped trials" in text.out
    assert "trials stopped, not failed, in 1 row(s): ACT: 1 of 1" in text.err and "--allow-stops" in text.err
    assert main([*argv, "--allow-stops"]) == 0  # resumed: the stops are read back from trial_status.csv
    assert "ACT: 1 of 1" in capsys.readouterr().err and len(calls) == 2
    clean = tmp_path / "clean"
    evaluate2, _ = _stopping_evaluate(stop_calls=())
    monkeypatch.setattr(steps, "evaluate_checkpoint", evaluate2)
    assert main([*argv[:-1], str(clean)]) == 0 and "stopped" not in capsys.readouterr().err
