"""Deterministic evaluation: a checkpoint rollout in the simulator depends only on the
checkpoint, the seed and the settings, not on how loaded the machine is.

With measured wall-clock latency (`run_checkpoint(..., delay=None)`, the robot's path) this
test fails: the RTC prefix follows the load (e.g. 3 steps on the idle run, 8 on the loaded one).
"""

import time

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest
import torch

torch.set_num_threads(1)

TASK = "pick_and_place"
LOAD_S = 0.3  # a loaded machine: every inference takes >= 300 ms (ceil(9) -> the largest prefix, 8)


class SlowPolicy:
    """The same policy on a busy machine: every sample_actions call takes `seconds` longer."""

    def __init__(self, policy, seconds: float):
        self.policy, self.seconds = policy, seconds
        self.norm_stats = policy.norm_stats

    def sample_actions(self, *args, **kwargs):
        time.sleep(self.seconds)
        return self.policy.sample_actions(*args, **kwargs)

    def reset(self):
        self.policy.reset()


class RecordingEnv:
    """The env, with every action it is stepped with kept."""

    def __init__(self, env):
        self.env, self.actions = env, []

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def __getattr__(self, name):
        return getattr(self.env, name)


@pytest.fixture(scope="module")
def tiny_policy():
    from omega0.data import NormStats
    from omega0.models import Omega0Policy, get_config

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    stats = NormStats.from_arrays(rng.normal(size=(64, 49)).astype(np.float32),
                                  rng.normal(size=(64, 66)).astype(np.float32), "g1_dex3")
    policy = Omega0Policy(get_config("tiny"), stats).eval()
    with torch.no_grad():  # adaLN-Zero starts as a constant policy: wake it up so noise and images matter
        for p in policy.parameters():
            if not p.any():
                p.normal_(0.0, 0.05)
    return policy


def _rollout(env, policy, seed, delay):
    from omega0.eval.rollout import run_checkpoint

    rec = RecordingEnv(env)
    stages, steps = run_checkpoint(rec, seed, policy, 20, None, execute=8, delay=delay)
    return stages, steps, np.stack(rec.actions), env.world.robot_state().copy()


@pytest.mark.slow
@pytest.mark.parametrize("delay", [2])
def test_checkpoint_rollout_is_identical_on_an_idle_and_a_loaded_machine(tiny_policy, delay):
    from omega0.sim.collect import load_codec, make_env

    env = make_env(TASK, codec=load_codec(), max_steps=20, render=True)
    try:
        idle = _rollout(env, tiny_policy, seed=7, delay=delay)
        loaded = _rollout(env, SlowPolicy(tiny_policy, LOAD_S), seed=7, delay=delay)
    finally:
        env.close()
    assert np.ptp(idle[2][8:, :64], axis=0).max() > 1e-3  # the policy really moves (not a held command)
    assert idle[0] == loaded[0] and idle[1] == loaded[1] == 20  # stages, steps
    np.testing.assert_array_equal(idle[2], loaded[2])  # every command, bit for bit
    np.testing.assert_array_equal(idle[3], loaded[3])  # where the robot ended up
