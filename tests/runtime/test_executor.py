import numpy as np
import pytest

from omega0.embodiment import LATENT_DIM
from omega0.runtime.executor import (
    EXECUTOR_PRESETS,
    ExecutorConfig,
    RecedingHorizonExecutor,
    get_executor_config,
)

from .conftest import ScriptedPolicy, observation


def run(executor, steps, task="test task"):
    executor.reset(task)
    return np.stack([executor.act(observation(t)) for t in range(steps)])


def latent0(actions, norm_stats):
    """Back to normalized units (dim 0) to compare with the scripted chunk values."""
    return norm_stats.normalize_action(actions)[:, 0]


def test_replans_every_k_steps_and_is_time_aligned(norm_stats):
    policy = ScriptedPolicy(norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0), seed=0)
    actions = run(ex, 40)
    assert policy.calls == 5
    assert [c["t0"] for c in policy.log] == [0, 8, 16, 24, 32]
    # executed action at step t is the chunk's prediction for step t, denormalized exactly once
    np.testing.assert_allclose(latent0(actions, norm_stats), 0.01 * np.arange(40), atol=1e-6)
    np.testing.assert_allclose(actions[:, 0], 0.01 * np.arange(40) * 2.0 + 1.0, atol=1e-5)
    np.testing.assert_allclose(actions[:, LATENT_DIM:], 0.5)
    assert [u.obs_step for u in ex.updates] == [0, 8, 16, 24, 32]


@pytest.mark.parametrize("honor_prefix", [True, False])
def test_prefix_is_the_unexecuted_part_and_kept_exactly(norm_stats, honor_prefix):
    policy = ScriptedPolicy(offset=0.5, honor_prefix=honor_prefix, norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=4, overlap=0), seed=0)
    ex.reset("t")
    first = None
    for t in range(12):
        ex.act(observation(t))
        if t == 0:
            first = ex.plan[1].copy()
    assert policy.log[0]["prefix"] is None
    prefix = policy.log[1]["prefix"][0]  # (M, 66) normalized
    np.testing.assert_array_equal(prefix, first[8:12])
    start, plan = ex.plan
    assert start == 8
    np.testing.assert_array_equal(plan[:4], first[8:12])  # reproduced exactly, whatever the policy did
    # after the prefix, the new chunk's own values (offset 0.5 for call 1)
    np.testing.assert_allclose(plan[4:, 0], 0.01 * (8 + np.arange(4, 25)) + 0.5, atol=1e-6)


def test_blending_weights(norm_stats):
    O = 3  # noqa: E741  (the overlap, named O as in the executor's timing contract)
    policy = ScriptedPolicy(offset=1.0, norm_stats=norm_stats)  # every new chunk jumps by +1
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=O), seed=0)
    got = latent0(run(ex, 16), norm_stats)
    base = 0.01 * np.arange(16)
    np.testing.assert_allclose(got[:8], base[:8], atol=1e-6)
    alphas = np.array([(j + 1) / (O + 1) for j in range(O)])  # 1/4, 2/4, 3/4
    np.testing.assert_allclose(got[8:11], base[8:11] + alphas * 1.0, atol=1e-6)
    np.testing.assert_allclose(got[11:16], base[11:16] + 1.0, atol=1e-6)


def test_blending_starts_after_the_prefix(norm_stats):
    policy = ScriptedPolicy(offset=1.0, honor_prefix=False, norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=2, overlap=2), seed=0)
    got = latent0(run(ex, 14), norm_stats)
    base = 0.01 * np.arange(14)
    np.testing.assert_allclose(got[8:10], base[8:10], atol=1e-6)  # prefix: the old plan itself
    np.testing.assert_allclose(got[10:12], base[10:12] + np.array([1 / 3, 2 / 3]), atol=1e-6)
    np.testing.assert_allclose(got[12:14], base[12:14] + 1.0, atol=1e-6)


def test_deterministic_given_seed(norm_stats):
    def actions(seed):
        policy = ScriptedPolicy(noise_scale=0.1, norm_stats=norm_stats)
        return run(RecedingHorizonExecutor(policy, ExecutorConfig(prefix=3), seed=seed), 30)

    a, b, c = actions(7), actions(7), actions(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_noise_is_passed_and_episodes_differ(norm_stats):
    policy = ScriptedPolicy(norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=0), seed=3)
    run(ex, 1)
    run(ex, 1)
    n0, n1 = policy.log[0]["noise"], policy.log[1]["noise"]
    assert n0.shape == (1, 25, 66)
    assert not np.allclose(n0, n1)  # a new episode draws new noise


def test_noise_scale_is_the_sampling_temperature(norm_stats):
    def noises(scale, policy_scale=None, seed=3):
        policy = ScriptedPolicy(norm_stats=norm_stats)
        if policy_scale is not None:
            policy.sample_noise_scale = policy_scale  # what a checkpoint's config.diffusion says
        run(RecedingHorizonExecutor(policy, ExecutorConfig(prefix=0, noise_scale=scale), seed=seed), 9)
        return [c["noise"] for c in policy.log]

    full, half, zero = noises(None), noises(0.5), noises(0.0)
    own, overridden = noises(None, policy_scale=0.25), noises(1.0, policy_scale=0.25)
    assert len(full) == 2  # two updates in 9 steps at K = 8
    for f, h, z, o, v in zip(full, half, zero, own, overridden, strict=True):
        np.testing.assert_allclose(h, 0.5 * f, rtol=1e-6)  # the same draw, scaled
        assert not z.any()
        np.testing.assert_allclose(o, 0.25 * f, rtol=1e-6)  # the policy's own temperature by default
        np.testing.assert_array_equal(v, f)  # the executor's setting wins
    with pytest.raises(ValueError, match="noise_scale"):
        ExecutorConfig(noise_scale=1.5)


def test_auto_prefix_follows_measured_delay(norm_stats):
    # every inference takes >= 70 ms: at 30 Hz that is ceil(2.1) >= 3 control steps
    policy = ScriptedPolicy(delays={0: 0.07, 1: 0.07}, norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(prefix=None, max_prefix=8), seed=0)
    run(ex, 17)
    assert ex.updates[0].prefix_len == 0  # nothing to reuse yet
    assert 3 <= ex.updates[1].prefix_len <= 8
    assert ex.updates[1].prefix_len == len(policy.log[1]["prefix"][0])


def test_config_validation_and_presets():
    with pytest.raises(ValueError, match="execute"):
        ExecutorConfig(horizon=25, execute=26)
    with pytest.raises(ValueError, match="overlap"):
        ExecutorConfig(horizon=25, execute=20, max_prefix=5, overlap=6)
    with pytest.raises(ValueError, match="prefix"):
        ExecutorConfig(prefix=9)
    with pytest.raises(KeyError, match="rtc_blend"):
        get_executor_config("rtc_blnd")
    assert get_executor_config("paper", execute=4).execute == 4
    assert EXECUTOR_PRESETS["no_rtc_no_blend"].prefix == 0


def test_act_before_reset_and_bad_policy_output(norm_stats):
    policy = ScriptedPolicy(horizon=10, norm_stats=norm_stats)
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(horizon=25), seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        ex.act(observation(0))
    ex.reset("t")
    with pytest.raises(ValueError, match="shape"):
        ex.act(observation(0))


def test_the_state_is_normalized_once_before_the_policy(real_norm_stats):
    """The policy gets `norm_stats.normalize_state(state)` (float32), never the raw state, and the
    observation the caller passed is left as it was."""
    import torch

    from omega0.data.keys import STATE

    class Recorder(ScriptedPolicy):
        def sample_actions(self, observation, prefix=None, noise=None, steps=None):
            self.states.append(observation[STATE].clone())
            return super().sample_actions(observation, prefix=prefix, noise=noise, steps=steps)

    policy = Recorder(norm_stats=real_norm_stats)
    policy.states = []
    ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0), seed=0)
    ex.reset("test task")
    raw = [observation(t) for t in range(9)]
    for obs in raw:
        obs[STATE] = obs[STATE] * 0.5 + 3.0
        before = obs[STATE].copy()
        ex.act(obs)
        np.testing.assert_array_equal(obs[STATE], before)
    assert len(policy.states) == 2
    for got, t in zip(policy.states, (0, 8), strict=True):
        want = real_norm_stats.normalize_state(torch.from_numpy(raw[t][STATE][None]))
        assert got.dtype == torch.float32 and torch.equal(got, want)


def test_only_the_views_the_policy_reads_are_passed_to_it(norm_stats):
    """A policy with `image_keys(task)` gets those views alone: the others are never read (a lazy
    simulator observation then never renders them); one without it gets every view."""
    from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO
    from omega0.data.keys import VIEW_KEYS as VIEWS

    class Recorder(ScriptedPolicy):
        def sample_actions(self, observation, prefix=None, noise=None, steps=None):
            self.seen.append(sorted(k for k in observation if k in VIEWS))
            return super().sample_actions(observation, prefix=prefix, noise=noise, steps=steps)

    class Counting(dict):
        def __init__(self, *a):
            super().__init__(*a)
            self.read = set()

        def __getitem__(self, key):
            self.read.add(key)
            return super().__getitem__(key)

    def obs():
        o = observation(0)
        o[IMAGE_EXO] = o[IMAGE_EGO].copy()
        o[DEPTH_EXO] = np.zeros(o[IMAGE_EGO].shape[:2], np.uint16)
        return Counting(o)

    for image_keys, want in (((IMAGE_EXO,), [IMAGE_EXO]), (None, sorted([IMAGE_EGO, IMAGE_EXO, DEPTH_EXO]))):
        policy = Recorder(norm_stats=norm_stats)
        policy.seen, asked = [], []
        if image_keys is not None:
            policy.image_keys = lambda task, keys=image_keys, asked=asked: asked.append(task) or keys
        ex = RecedingHorizonExecutor(policy, ExecutorConfig(execute=8, prefix=0, overlap=0), seed=0)
        ex.reset("wipe the table")
        o = obs()
        ex.act(o)
        assert policy.seen == [want] and sorted(k for k in o.read if k in VIEWS) == want
        assert asked == (["wipe the table"] if image_keys else [])


def test_a_hanging_policy_holds_then_stops_without_a_deadline(norm_stats):
    """Issue 31 #6: without `deadline_s` a 3 s hang blocked the synchronous act() with no hold and no
    stop. With the default `hang_timeout_s` act() returns: the chunk continues, then holds, then stops."""
    import threading

    from omega0.runtime.safety import SafetyConfig, SafetyStop

    policy = ScriptedPolicy(norm_stats=norm_stats)
    release = threading.Event()
    policy.gates[1] = release  # the second inference hangs until released
    cfg = ExecutorConfig(execute=8, prefix=0, overlap=0, hang_timeout_s=0.2, safety=SafetyConfig(max_hold_steps=3))
    assert ExecutorConfig().hang_timeout_s == 5.0 and ExecutorConfig().deadline_s is None
    ex = RecedingHorizonExecutor(policy, cfg, seed=0)
    ex.reset("t")
    try:
        for t in range(25):  # step 8 launches the hung call; the first chunk covers steps 0..24
            assert np.all(np.isfinite(ex.act(observation(t))))
        for t in range(25, 28):  # nothing covers these: the last command is held
            ex.act(observation(t))
        assert ex.guard.held_in_a_row == 3
        with pytest.raises(SafetyStop, match="held 4 steps in a row.*inference has been running"):
            ex.act(observation(28))
    finally:
        release.set()
        ex.close()
    with pytest.raises(ValueError, match="hang_timeout_s"):
        ExecutorConfig(hang_timeout_s=float("nan"))
