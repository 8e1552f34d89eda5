import threading

import numpy as np
import pytest

from omega0.runtime.executor import AsyncExecutor, ExecutorConfig, RecedingHorizonExecutor, check_async_timing

from .conftest import ScriptedPolicy, observation
from runtime_fixtures import FakeClock, ToyController


def test_refuses_configs_that_break_d_le_k_le_h_minus_d():
    with pytest.raises(ValueError, match=r"d <= K <= H - d.*d=9.*K=8.*H=25"):
        check_async_timing(25, 8, 9)
    with pytest.raises(ValueError, match="d <= K <= H - d"):
        AsyncExecutor(ScriptedPolicy(), ExecutorConfig(horizon=25, execute=20, max_prefix=5, expected_delay=6))
    with pytest.raises(ValueError, match="d <= K <= H - d"):
        AsyncExecutor(ScriptedPolicy(), ExecutorConfig(execute=4, expected_delay=5))
    AsyncExecutor(ScriptedPolicy(), ExecutorConfig(execute=8, expected_delay=8)).close()  # d = K = H - 17: fine


def _drive_with_release(policy, ex, steps, release_at, call):
    """Step the executor; the inference `call` is released just before step `release_at`."""
    out = []
    ex.reset("t")
    for t in range(steps):
        if t == release_at:
            policy.gates[call].set()
            assert ex.wait_for_inference(5)  # the result is in before step `release_at` acts
        out.append(ex.act(observation(t)))
    return np.stack(out)


def test_passed_actions_are_skipped_never_replayed(norm_stats):
    policy = ScriptedPolicy(offset=1.0, norm_stats=norm_stats)
    policy.gates[1] = threading.Event()  # the update observed at step 8 returns at step 11
    ex = AsyncExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0, expected_delay=3), seed=0)
    got = norm_stats.normalize_action(_drive_with_release(policy, ex, 20, release_at=11, call=1))[:, 0]
    ex.close()
    base = 0.01 * np.arange(20)
    np.testing.assert_allclose(got[:11], base[:11], atol=1e-6)  # chunk 0 ran on while chunk 1 was computed
    np.testing.assert_allclose(got[11:16], base[11:16] + 1.0, atol=1e-6)  # chunk 1 from its index 3 on
    rec = ex.updates[1]
    assert (rec.obs_step, rec.arrival_step, rec.skipped) == (8, 11, 3)
    assert ex.delay_estimate == 3


def test_async_prefix_is_what_runs_during_inference(norm_stats):
    policy = ScriptedPolicy(offset=1.0, honor_prefix=False, norm_stats=norm_stats)
    policy.gates[1] = threading.Event()
    policy.gates[2] = threading.Event()
    policy.gates[2].set()
    ex = AsyncExecutor(policy, ExecutorConfig(execute=8, prefix=None, overlap=0, expected_delay=3), seed=0)
    _drive_with_release(policy, ex, 20, release_at=11, call=1)
    assert ex.wait_for_inference(5)  # the update launched at step 16 finishes in the background
    assert len(policy.log) == 3
    ex.close()
    # before any measurement the prefix is expected_delay long; then the measured d = 3
    assert ex.updates[1].prefix_len == 3
    assert ex.updates[2].prefix_len == 3
    first_plan_rows = 0.01 * np.arange(8, 11)
    np.testing.assert_allclose(policy.log[1]["prefix"][0, :, 0], first_plan_rows, atol=1e-6)


@pytest.mark.slow
def test_missed_deadline_lets_the_chunk_continue(norm_stats):
    """On a fake clock: the first inference (0.15 s, past the 0.1 s deadline) is waited for, as nothing
    else could run; the one launched at step 8 (0.5 s) is not: step 8 returns while it still runs."""
    clock = FakeClock()
    policy = ScriptedPolicy(offset=1.0, delays={0: 0.15, 1: 0.5}, norm_stats=norm_stats, clock=clock, waited={0})
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0, deadline_s=0.1), seed=0,
                                 clock=clock)
    ex.reset("t")
    got = []
    for t in range(12):
        got.append(ex.act(observation(t)))
        if t == 8:
            assert policy.calls == 2 and not policy.finished.is_set()  # did not wait for the late inference
    assert not ex.updates[0].dropped  # late too, but with no chunk running it is used
    clock.advance(0.5)  # the robot's time passes: the inference of step 8 finishes, 0.5 s after it began
    assert ex.wait_for_inference(5)
    for t in range(12, 20):
        got.append(ex.act(observation(t)))
    ex.close()
    z = norm_stats.normalize_action(np.stack(got))[:, 0]
    assert ex.updates[1].dropped
    base = 0.01 * np.arange(20)
    # the late chunk (offset +1) never shows; the next update (call 2, offset +2) starts at step 12
    np.testing.assert_allclose(z[:12], base[:12], atol=1e-6)
    np.testing.assert_allclose(z[12:20], base[12:20] + 2.0, atol=1e-6)
    assert np.max(np.abs(np.diff(z[:12]))) < 0.02  # no jump while the late chunk was dropped


def test_async_late_result_past_deadline_is_dropped(norm_stats):
    """On a fake clock, 20 ms per control step: the inference launched at step 8 takes 0.25 s of the
    robot's time, past the 50 ms deadline, so its chunk never runs."""
    clock = FakeClock()
    policy = ScriptedPolicy(offset=1.0, delays={1: 0.25}, norm_stats=norm_stats, clock=clock)
    ex = AsyncExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0, expected_delay=3, deadline_s=0.05),
                       clock=clock)
    ex.reset("t")
    got = []
    for t in range(30):
        got.append(ex.act(observation(t)))
        clock.sleep(0.02)
    ex.close()
    assert ex.updates[1].dropped
    z = norm_stats.normalize_action(np.stack(got))[:, 0]
    assert not np.any(np.isclose(z - 0.01 * np.arange(30), 1.0))  # chunk 1 never executed


def test_async_robot_loop_keeps_the_control_rate(norm_stats):
    """Inference (150 ms, ~4.5 control steps) runs while the chunk executes: steps never wait on it.
    On a fake clock: the robot's time passes only in the loop's sleeps (and while it waits for the first
    chunk), so a step that waited for a later inference would show its 150 ms."""
    from omega0.data.keys import IMAGE_EGO
    from omega0.runtime.loop import RobotLoop

    clock = FakeClock()
    policy = ScriptedPolicy(norm_stats=norm_stats, clock=clock, delays={i: 0.15 for i in range(20)}, waited={0})
    ex = AsyncExecutor(policy, ExecutorConfig(execute=8, prefix=None, overlap=2, expected_delay=5), seed=0,
                       clock=clock)
    loop = RobotLoop(ex, ToyController(), observe=lambda s: {IMAGE_EGO: np.zeros((8, 8, 3), np.uint8)},
                     realtime=True, clock=clock, sleep=clock.sleep)
    stats = loop.run("t", max_steps=40)
    ex.close()
    assert stats.steps == 40 and stats.stopped is None
    assert stats.step_s[0] == pytest.approx(0.15)  # the first chunk is waited for
    assert max(stats.step_s[1:]) < 0.1, stats.step_s  # no later one is
    later = [u for u in ex.updates[1:] if u.arrival_step is not None]
    assert later and all(u.skipped >= 2 and not u.dropped for u in later), later  # >= 150 ms passed
    for i, u in enumerate(later[1:], start=1):  # auto prefix = max delay measured so far (window 10)
        assert u.prefix_len == min(8, max(1, max(v.skipped for v in later[:i])))
