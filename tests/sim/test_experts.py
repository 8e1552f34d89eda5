"""Scripted experts solve their tasks through the World directly (no codec, no rendering)."""

import numpy as np
import pytest

from omega0.sim.env import HouseholdEnv
from omega0.sim.experts import EXPERTS, WINDOW, make_expert
from omega0.sim.experts.validate import run_expert
from omega0.sim.tasks import TASKS
from omega0.sim.types import WholeBodyTarget


def test_every_task_has_an_expert():
    assert set(TASKS) <= set(EXPERTS)
    with pytest.raises(KeyError, match="did you mean"):
        make_expert("pick_and_plac", None, None)


def test_reference_window_contract():
    with HouseholdEnv("pick_and_place", render=False) as env:
        env.reset(seed=0)
        expert = make_expert("pick_and_place", env.world, env.layout, np.random.default_rng(0))
        first = expert.reference(env.world)
        assert len(first) == WINDOW and all(isinstance(f, WholeBodyTarget) for f in first)
        env.step_target(first[0])
        second = expert.reference(env.world)
        # The window slides by one frame per step.
        np.testing.assert_allclose(second[0].to_vector(), first[1].to_vector(), atol=1e-6)
        assert not expert.done
        vecs = np.array([f.to_vector() for f in second])  # (W, 35)
        assert np.isfinite(vecs).all()


# One seed per task in the default run (about 1-8 s each); more in the slow sweep.
@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_solves_task(name):
    trial = run_expert(name, seed=11)
    assert trial.failure is None, trial.failure
    assert trial.success, (trial.stages, trial.steps)
    assert trial.steps < make_task_steps(name)


def make_task_steps(name):
    from omega0.sim.tasks import make_task

    return make_task(name).max_steps()


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TASKS))
def test_expert_success_rate_sweep(name):
    seeds = range(200, 210)
    results = [run_expert(name, s) for s in seeds]
    rate = np.mean([r.success for r in results])
    assert rate >= 0.9, [(r.seed, r.stages, r.failure) for r in results if not r.success]


def test_expert_through_env_stages_latch_in_order():
    """A correct expert run completes the stages one after another, in their order."""
    with HouseholdEnv("wipe_table", render=False) as env:
        env.reset(seed=5)
        expert = make_expert("wipe_table", env.world, env.layout, np.random.default_rng(0))
        seen = []
        for _ in range(env.max_steps):
            _, _, terminated, truncated, info = env.step_target(expert.reference(env.world)[0])
            if not seen or info["stages"] != seen[-1]:
                seen.append(list(info["stages"]))
            if terminated or truncated:
                break
        assert seen[-1] == [1, 1, 1]
        for s in seen:
            k = sum(s)
            assert s == [1] * k + [0] * (len(s) - k)
        assert len(seen) >= 3  # stages completed at different steps, not all at once


# Seeds on which earlier experts failed through the shipped latent controller (a door swung
# faster than the gait could step, a grasp that pushed the cloth away, an item dropped on the
# bin's rim); each exercises a recovery the experts now have.
@pytest.mark.parametrize("name,seed", [("wipe_table", 105), ("pick_garbage", 112), ("retrieve_from_fridge", 102)])
def test_expert_through_the_latent_controller(name, seed):
    from omega0.sim.collect import load_codec, make_env, run_expert_episode

    codec = load_codec()
    env = make_env(name, codec=codec, render=False)
    try:
        ep = run_expert_episode(env, seed, codec, record_images=False)
    finally:
        env.close()
    assert ep.failure is None, ep.failure
    assert ep.success, ep.stages
