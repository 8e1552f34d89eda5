import logging

import numpy as np
import pytest

from omega0.embodiment import LATENT_DIM
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.safety import CommandGuard, SafetyConfig, SafetyStop

from .conftest import ScriptedPolicy, observation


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
