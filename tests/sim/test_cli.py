"""`omega0 sim tasks` lists every task with its stages and time limit (issue 15 #13)."""

import json

from omega0.cli import main
from omega0.sim.tasks import TASKS


def test_sim_tasks_lists_names_stages_and_time_limits(capsys):
    assert main(["sim", "tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == list(TASKS)
    for row in rows:
        cls = TASKS[row["name"]]
        assert row["stages"] == list(cls.stages) and row["stages"]
        assert row["time_limit_s"] == cls.time_limit_s and row["max_steps"] == round(cls.time_limit_s * 30)
    assert main(["sim", "tasks"]) == 0
    text = capsys.readouterr().out
    for name, cls in TASKS.items():
        assert f"{name}  (time limit {cls.time_limit_s:g} s" in text
        assert f"  {len(cls.stages)}. {cls.stages[-1]}" in text
