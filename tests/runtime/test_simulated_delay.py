"""Simulated latency: with `simulated_delay` the executor's actions do not depend on how long
inference really takes, so a rollout is the same on an idle and on a loaded machine."""


import numpy as np
import pytest
import torch

from omega0.runtime.executor import AsyncExecutor, ExecutorConfig, RecedingHorizonExecutor

from .conftest import ScriptedPolicy, observation
from runtime_fixtures import FakeClock

torch.set_num_threads(1)

LOAD_S = 0.12  # a loaded machine: every inference takes >= 120 ms (ceil(3.6) = 4 steps at 30 Hz)


def rollout(executor_cls, cfg, norm_stats, sleep_s=0.0, steps=41, seed=5):
    """(actions (T, 66), update records, policy call log) of one episode."""
    policy = ScriptedPolicy(offset=0.3, noise_scale=0.1, norm_stats=norm_stats,
                            delays={i: sleep_s for i in range(steps)} if sleep_s else None)
    with executor_cls(policy, cfg, seed=seed) as ex:
        ex.reset("test task")
        actions = np.stack([ex.act(observation(t)) for t in range(steps)])
        return actions, ex.updates, policy.log


def assert_same_rollout(a, b):
    (acts_a, upd_a, log_a), (acts_b, upd_b, log_b) = a, b
    np.testing.assert_array_equal(acts_a, acts_b)  # bit for bit
    assert [(u.obs_step, u.prefix_len, u.arrival_step, u.skipped, u.dropped) for u in upd_a] == \
           [(u.obs_step, u.prefix_len, u.arrival_step, u.skipped, u.dropped) for u in upd_b]
    assert len(log_a) == len(log_b)
    for x, y in zip(log_a, log_b, strict=False):
        assert x["t0"] == y["t0"]
        np.testing.assert_array_equal(x["noise"], y["noise"])
        if x["prefix"] is None or y["prefix"] is None:
            assert x["prefix"] is None and y["prefix"] is None
        else:
            np.testing.assert_array_equal(x["prefix"], y["prefix"])


@pytest.mark.slow
@pytest.mark.parametrize("delay,deadline_s", [(0, None), (2, None), (5, None), (1, 0.05), (3, 0.05)])
def test_sync_rollout_is_identical_on_an_idle_and_a_loaded_machine(norm_stats, delay, deadline_s):
    cfg = ExecutorConfig(prefix=None, max_prefix=8, simulated_delay=delay, deadline_s=deadline_s)
    idle = rollout(RecedingHorizonExecutor, cfg, norm_stats)
    loaded = rollout(RecedingHorizonExecutor, cfg, norm_stats, sleep_s=LOAD_S)
    assert_same_rollout(idle, loaded)
    updates = idle[1]
    # the deadline compares the simulated latency d / fps, never the 120 ms actually spent
    late = deadline_s is not None and delay / 30.0 > deadline_s
    assert any(u.dropped for u in updates) == late
    if not late:
        assert [u.prefix_len for u in updates] == [0] + [min(8, max(1, delay))] * (len(updates) - 1)


@pytest.mark.slow
def test_async_rollout_is_identical_on_an_idle_and_a_loaded_machine(norm_stats):
    cfg = ExecutorConfig(execute=8, prefix=None, simulated_delay=3)
    idle = rollout(AsyncExecutor, cfg, norm_stats)
    loaded = rollout(AsyncExecutor, cfg, norm_stats, sleep_s=LOAD_S)
    assert_same_rollout(idle, loaded)
    later = [u for u in idle[1][1:] if u.arrival_step is not None]  # the last one is still in flight
    assert later and all(u.arrival_step == u.obs_step + 3 and u.skipped == 3 and u.prefix_len == 3 for u in later)
    assert idle[1][0].arrival_step == 0  # start-up: nothing runs, the robot waits for the first chunk


def test_wall_clock_path_depends_on_load_and_the_simulated_one_does_not(norm_stats):
    """Why simulation needs `simulated_delay`: with measured latency (None, the robot's path)
    the RTC prefix, and so the actions, change with machine load. A fake clock makes the
    loaded machine exact: each inference advances it by `latency` seconds."""
    clock = FakeClock(0.0)

    def run(simulated_delay, latency):
        policy = ScriptedPolicy(offset=0.3, noise_scale=0.1, norm_stats=norm_stats)
        sample = policy.sample_actions

        def slow(*args, **kwargs):
            clock.advance(latency)
            return sample(*args, **kwargs)

        policy.sample_actions = slow
        ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=None, simulated_delay=simulated_delay), seed=5,
                                     clock=clock)
        ex.reset("test task")
        actions = np.stack([ex.act(observation(t)) for t in range(33)])
        return actions, [u.prefix_len for u in ex.updates]

    (idle, idle_m), (loaded, loaded_m) = run(None, 0.02), run(None, 0.2)
    assert idle_m[1:] == [1] * 4 and loaded_m[1:] == [6] * 4  # ceil(0.6), ceil(6.0) control steps
    assert not np.array_equal(idle, loaded)
    (idle, idle_m), (loaded, loaded_m) = run(2, 0.02), run(2, 0.2)
    assert idle_m == loaded_m == [0, 2, 2, 2, 2]
    np.testing.assert_array_equal(idle, loaded)


def test_simulated_delay_is_validated():
    with pytest.raises(ValueError, match="simulated_delay"):
        ExecutorConfig(simulated_delay=-1)
    with pytest.raises(ValueError, match="d <= K"):  # async: d = simulated_delay must fit d <= K <= H - d
        AsyncExecutor(ScriptedPolicy(), ExecutorConfig(execute=8, max_prefix=8, simulated_delay=9))
