import json

import pytest

from omega0.cli import main
from omega0.eval.metrics import (
    TrialResult,
    TrialsFileError,
    read_trials_csv,
    score_trials,
    write_trials_csv,
)


def test_score_counts_later_stages_but_progress_stops_at_first_failure():
    # Early failure followed by later successes: score counts them, progress does not.
    r = TrialResult("wipe_table", 0, (0, 1, 1))
    assert not r.success
    assert r.score == 2
    assert r.progress == 0.0
    r = TrialResult("wipe_table", 1, (1, 0, 1))
    assert r.score == 2 and r.progress == pytest.approx(1 / 3)
    assert TrialResult("wipe_table", 2, (1, 1, 1)).progress == 1.0


def test_report_aggregates_per_task_and_overall():
    results = [
        TrialResult("a", 0, (1, 1, 1)),
        TrialResult("a", 1, (0, 1, 1)),
        TrialResult("b", 0, (1, 0, 0, 0, 1)),
        TrialResult("b", 1, (1, 1, 1, 1, 1)),
    ]
    rep = score_trials(results)
    a, b = rep["tasks"]["a"], rep["tasks"]["b"]
    assert a == {"trials": 2, "stages": 3, "success_rate": 50.0, "score": 2.5, "progress": 50.0}
    assert b["score"] == 3.5 and b["progress"] == pytest.approx(100 * (0.2 + 1.0) / 2)
    o = rep["overall"]
    assert o["score"] == 6.0 and o["score_max"] == 8
    assert o["success_rate"] == 50.0
    assert o["progress"] == pytest.approx((50.0 + 60.0) / 2)


def test_csv_round_trip(tmp_path):
    results = [TrialResult("t", i, (i % 2, 1, 0)) for i in range(4)]
    path = tmp_path / "trials.csv"
    write_trials_csv(path, results)
    assert path.read_text().splitlines()[0] == "task,trial,stage,completed"
    assert read_trials_csv(path) == results


def _write(tmp_path, text):
    p = tmp_path / "t.csv"
    p.write_text(text)
    return p


def test_missing_stage_is_named_by_task_trial_and_stage(tmp_path):
    p = _write(tmp_path, "task,trial,stage,completed\nx,0,1,1\nx,0,2,1\nx,1,1,0\n")
    with pytest.raises(TrialsFileError, match=r"task 'x' trial 1 is missing stage 2"):
        read_trials_csv(p)


def test_bad_value_and_bad_row_are_named_by_line(tmp_path):
    p = _write(tmp_path, "task,trial,stage,completed\nx,0,1,1\nx,0,2,2\nx,zero,3,1\nx,0\n")
    with pytest.raises(TrialsFileError) as e:
        read_trials_csv(p)
    msg = str(e.value)
    assert "t.csv:3: completed must be 0 or 1" in msg
    assert "t.csv:4: trial and stage must be integers" in msg
    assert "t.csv:5: expected 4 fields" in msg


def test_bad_header(tmp_path):
    with pytest.raises(TrialsFileError, match="header"):
        read_trials_csv(_write(tmp_path, "task,trial,completed\n"))


def test_cli_score_json_and_plot(tmp_path, capsys):
    p = _write(tmp_path, "task,trial,stage,completed\nx,0,1,0\nx,0,2,1\nx,1,1,1\nx,1,2,1\n")
    assert main(["eval", "score", str(p), "--json", "--plot", str(tmp_path / "plots")]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["tasks"]["x"] == {"trials": 2, "stages": 2, "success_rate": 50.0, "score": 1.5, "progress": 50.0}
    assert rep["overall"] == {"success_rate": 50.0, "score": 1.5, "score_max": 2, "progress": 50.0}
    for name in ("success_rate.png", "score.png", "progress.png", "report.md"):
        assert (tmp_path / "plots" / name).stat().st_size > 0


def test_cli_score_reports_bad_file_and_exits_2(tmp_path, capsys):
    p = _write(tmp_path, "task,trial,stage,completed\nx,0,1,7\n")
    assert main(["eval", "score", str(p)]) == 2
    assert "completed must be 0 or 1" in capsys.readouterr().err


@pytest.mark.parametrize("stage", [101, 50_000_000])
def test_a_stage_number_above_the_cap_is_one_error_not_one_per_missing_stage(tmp_path, stage):
    p = _write(tmp_path, f"task,trial,stage,completed\nA,0,1,1\nA,0,{stage},1\n")
    with pytest.raises(TrialsFileError) as e:
        read_trials_csv(p)
    assert str(e.value) == f"{p}:3: stage must be in [1, 100] (stages are numbered from 1), got {stage}"


def test_missing_stages_are_summarized_as_ranges_and_long_error_lists_are_cut(tmp_path):
    rows = [f"x,0,{s},1" for s in range(1, 11)] + [f"x,1,{s},1" for s in (1, 2, 9)]
    p = _write(tmp_path, "task,trial,stage,completed\n" + "\n".join(rows) + "\n")
    with pytest.raises(TrialsFileError, match=r"^\S+: task 'x' trial 1 is missing stages 3-8, 10 \(of 10\)$"):
        read_trials_csv(p)
    rows = [f"x,0,{s},7" for s in range(1, 31)]
    with pytest.raises(TrialsFileError) as e:
        read_trials_csv(_write(tmp_path, "task,trial,stage,completed\n" + "\n".join(rows) + "\n"))
    lines = str(e.value).splitlines()
    assert len(lines) == 21 and lines[-1] == "... and 10 more problems"


def test_cli_score_plot_to_a_file_or_with_dollar_task_names(tmp_path, capsys):
    """--plot onto a file is one line and exit 2; `$` in a task name is plotted as text (issue 15 #9)."""
    p = _write(tmp_path, "task,trial,stage,completed\n$x^$,0,1,1\ncost $5,0,1,0\n")
    (tmp_path / "file").write_text("x")
    assert main(["eval", "score", str(p), "--plot", str(tmp_path / "file")]) == 2
    err = capsys.readouterr().err
    assert "is a file; give a directory" in err and "Traceback" not in err
    assert main(["eval", "score", str(p), "--plot", str(tmp_path / "plots")]) == 0
    assert (tmp_path / "plots" / "report.md").is_file()
