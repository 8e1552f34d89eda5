from omega0 import demo


def test_progress_estimates_the_time_left_at_this_runs_pace(monkeypatch):
    """The estimate is the remaining steps' measured seconds, scaled by this run's pace so far."""
    now = [0.0]
    monkeypatch.setattr(demo.time, "perf_counter", lambda: now[0])
    per = demo.SECONDS_PER_UNIT
    p = demo.Progress([("cache", 1), ("train", 100), ("eval", 10)])
    first = (per["cache"] + 100 * per["train"] + 10 * per["eval"]) / 60
    assert p.start() == f"[step 1/3, 0.0 min so far, about {first:.0f} min left]"
    now[0] = 2 * per["cache"]  # the first step took twice as long as measured
    p.finish()
    left = 2 * (100 * per["train"] + 10 * per["eval"]) / 60
    assert p.start() == f"[step 2/3, {now[0] / 60:.1f} min so far, about {left:.0f} min left]"
    now[0] = 0.0
    fast = demo.Progress([("cache", 1), ("eval", 30)])
    now[0] = 0.1 * per["cache"]  # far faster: the pace is bounded below by half the measured time
    fast.finish()
    assert fast.start().endswith(f"about {0.5 * 30 * per['eval'] / 60:.0f} min left]")
