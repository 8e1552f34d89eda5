import logging
import threading
import time

import numpy as np
import pytest

from omega0.data.normalize import NormStats
from omega0.embodiment import ACTION_DIM, LATENT_DIM
from omega0.runtime.executor import AsyncExecutor, ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.safety import CommandGuard, SafetyConfig, SafetyStop

from .conftest import EMBODIMENT, STATE_DIM, ScriptedPolicy, observation


def test_nan_latent_is_never_sent_last_valid_is_held(norm_stats, caplog):
    policy = ScriptedPolicy(norm_stats=norm_stats)
    policy.poison[0] = (3, float("nan"))  # chunk 0, row 3 (step 3) has a NaN
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=0, overlap=0), seed=0)
    ex.reset("t")
    with caplog.at_level(logging.WARNING, logger="omega0.runtime.safety"):
        actions = np.stack([ex.act(observation(t)) for t in range(6)])
    assert np.all(np.isfinite(actions))
    np.testing.assert_array_equal(actions[3], actions[2])  # held
    assert ex.guard.invalid_count == 1
    assert "non-finite" in caplog.text and "step 3" in caplog.text
    assert not np.allclose(actions[4], actions[3])  # valid again afterwards


def test_out_of_range_latent_is_held_and_stops_after_max_invalid(norm_stats):
    guard = CommandGuard(SafetyConfig(latent_limit=5.0, max_invalid=3), norm_stats)
    ok = np.zeros(66, np.float32)
    sent = guard.filter(ok, 0)
    bad = ok.copy()
    bad[7] = 6.0  # 6 stds: out of range
    for step in (1, 2):
        np.testing.assert_array_equal(guard.filter(bad, step), sent)
    with pytest.raises(SafetyStop, match="3 invalid"):
        guard.filter(bad, 3)


def test_inf_and_first_command_invalid_stops(norm_stats):
    guard = CommandGuard(SafetyConfig(), norm_stats)
    bad = np.zeros(66, np.float32)
    bad[0] = np.inf
    with pytest.raises(SafetyStop, match="no valid command"):
        guard.filter(bad, 0)


def test_hand_commands_clipped(norm_stats):
    guard = CommandGuard(SafetyConfig(), norm_stats)
    a = np.zeros(66, np.float32)
    a[LATENT_DIM:] = [1.7, -0.4]
    out = guard.filter(a, 0)
    np.testing.assert_array_equal(out[LATENT_DIM:], [1.0, 0.0])
    np.testing.assert_allclose(out[:LATENT_DIM], 1.0)  # latent denormalized once: 0 * std 2 + mean 1


def test_executor_raises_safety_stop_after_count(norm_stats):
    policy = ScriptedPolicy(norm_stats=norm_stats)
    policy.poison[0] = (1, 1e6)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=0, overlap=0, safety=SafetyConfig(max_invalid=1)))
    ex.reset("t")
    ex.act(observation(0))
    with pytest.raises(SafetyStop):
        ex.act(observation(1))


def test_safety_config_validation():
    with pytest.raises(ValueError, match="max_invalid"):
        SafetyConfig(max_invalid=0)
    with pytest.raises(ValueError, match="latent_limit"):
        SafetyConfig(latent_limit=float("nan"))
    with pytest.raises(ValueError, match="max_hold_steps"):
        SafetyConfig(max_hold_steps=-1)
    with pytest.raises(ValueError, match="jump_limit"):
        SafetyConfig(jump_limit=0)
    with pytest.raises(ValueError, match="max_stale_s"):
        SafetyConfig(max_stale_s=float("inf"))


# ---------------------------------------------------------------- issue 15 #11


def _heavy_tailed_stats() -> NormStats:
    """Stats of data whose latent dim 5 reaches ~15 stds (real sim data reach 14.7-15.9)."""
    rng = np.random.default_rng(0)
    action = rng.normal(0.0, 1.0, size=(4000, ACTION_DIM))
    action[:, LATENT_DIM:] = rng.uniform(0, 1, size=(4000, 2))
    action[:2, 5] = [16.0, -16.0]  # two rare frames: std ~1.06, so they sit at ~15 stds
    stats = NormStats.from_arrays(rng.normal(size=(4000, STATE_DIM)), action, EMBODIMENT)
    z = stats.normalize_action(stats.action.max)[5]
    assert 14.0 < z < 15.5, z
    return stats


def test_latent_limit_comes_from_the_data(caplog):
    """An action at the data's own extreme (~15 stds, beyond the old fixed 10) passes; one far
    beyond it, or beyond the data's extreme in an ordinary dim, is withheld."""
    stats = _heavy_tailed_stats()
    guard = CommandGuard(SafetyConfig(), stats)
    extreme = np.asarray(stats.normalize_action(stats.action.max), np.float32)  # every dim at its data max
    assert guard.problem(extreme) is None
    guard.filter(extreme, 0)
    assert guard.held_in_a_row == 0
    guard.reset()
    for dim, factor in ((5, 3.0), (0, 3.0)):
        far = np.zeros(ACTION_DIM, np.float32)
        far[dim] = factor * extreme[dim]
        reason = guard.problem(far)
        assert reason is not None and f"at dim {dim}" in reason and "out of range" in reason
    # a fixed limit still overrides the data's
    assert CommandGuard(SafetyConfig(latent_limit=10.0), stats).problem(extreme) is not None


def test_latent_jump_is_withheld():
    """-9.9 -> +9.9 stds in one step is withheld although both ends are within the limit."""
    guard = CommandGuard(SafetyConfig(max_invalid=5), ScriptedPolicy().norm_stats)
    low = np.zeros(ACTION_DIM, np.float32)
    low[:LATENT_DIM] = -9.9
    sent = guard.filter(low, 0)
    high = low.copy()
    high[:LATENT_DIM] = 9.9
    assert "jump" in guard.problem(high)
    np.testing.assert_array_equal(guard.filter(high, 1), sent)  # held
    assert guard.invalid_count == 1
    step = low.copy()
    step[:LATENT_DIM] = -9.0  # a small move is fine
    assert guard.problem(step) is None
    # limits from real stats: the data's range per dim (times jump_margin)
    stats = _heavy_tailed_stats()
    g = CommandGuard(SafetyConfig(), stats)
    span = (stats.normalize_action(stats.action.max) - stats.normalize_action(stats.action.min))[:LATENT_DIM]
    np.testing.assert_allclose(g.jump_limit, np.maximum(1.5 * span, 6.0), rtol=1e-6)


def test_hand_clipping_is_logged(norm_stats, caplog):
    guard = CommandGuard(SafetyConfig(), norm_stats)
    a = np.zeros(ACTION_DIM, np.float32)
    a[LATENT_DIM:] = [1.7, 0.5]
    with caplog.at_level(logging.WARNING, logger="omega0.runtime.safety"):
        guard.filter(a, 4)
    assert "step 4" in caplog.text and "clipped" in caplog.text and "1.7" in caplog.text
    assert guard.clipped_steps == 1


def test_hold_is_bounded_then_stops(norm_stats):
    guard = CommandGuard(SafetyConfig(max_hold_steps=3), norm_stats)
    guard.filter(np.zeros(ACTION_DIM, np.float32), 0)
    for t in (1, 2, 3):
        guard.hold(t, "inference late", invalid=False)
    with pytest.raises(SafetyStop, match="held 4 steps in a row"):
        guard.hold(4, "inference late", invalid=False)
    guard.reset()  # a new valid command ends a hold
    guard.filter(np.zeros(ACTION_DIM, np.float32), 0)
    for t in range(1, 4):
        guard.hold(t, "late", invalid=False)
    guard.filter(np.zeros(ACTION_DIM, np.float32), 4)
    guard.hold(5, "late", invalid=False)


def test_inference_hang_ends_in_safety_stop(norm_stats):
    """An inference that hangs: the executor holds the last command, then stops (not 95 repeats)."""
    policy = ScriptedPolicy(norm_stats=norm_stats)
    policy.gates[1] = threading.Event()  # the update observed at step 8 never returns
    ex = AsyncExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0, expected_delay=3,
                                              safety=SafetyConfig(max_hold_steps=10)), seed=0)
    ex.reset("t")
    sent = []
    try:
        with pytest.raises(SafetyStop, match="max_hold_steps=10"):
            for t in range(200):
                sent.append(ex.act(observation(t)))
    finally:
        policy.gates[1].set()
        ex.close()
    assert len(sent) == 25 + 10  # chunk 0 covers steps 0-24, then 10 held commands, then the stop


def test_stale_held_command_stops(norm_stats):
    guard = CommandGuard(SafetyConfig(max_stale_s=0.05, max_hold_steps=1000), norm_stats)
    guard.filter(np.zeros(ACTION_DIM, np.float32), 0)
    guard.hold(1, "late", invalid=False)  # fresh enough
    time.sleep(0.1)
    with pytest.raises(SafetyStop, match="old"):
        guard.hold(2, "late", invalid=False)
