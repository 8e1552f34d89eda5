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
@pytest.mark.slow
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
# bin's rim, clean_bed's balls flung over the dustpan's lip as it tipped); each exercises a recovery
# the experts now have.
@pytest.mark.slow
@pytest.mark.parametrize("name,seed", [("wipe_table", 105), ("pick_garbage", 112), ("retrieve_from_fridge", 102),
                                       ("clean_bed", 105)])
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


@pytest.mark.slow
def test_stance_jitter_moves_the_grasp_stance_and_the_expert_still_succeeds():
    """stance_jitter varies where pick_and_place's expert stands to grasp (within ±j in the stance's
    frame); j = 0 draws nothing and changes nothing."""
    from omega0.sim.motion.planner import se2_compose

    expert = EXPERTS["pick_and_place"].__new__(EXPERTS["pick_and_place"])
    expert.rng, expert.stance_jitter = np.random.default_rng(3), 0.0
    pose = np.array([1.0, -0.5, 0.7])
    np.testing.assert_array_equal(expert.jittered(pose), pose)
    assert expert.rng.bit_generator.state == np.random.default_rng(3).bit_generator.state  # nothing drawn
    expert.stance_jitter = 0.07
    moved = [expert.jittered(pose) for _ in range(50)]
    local = np.array([se2_compose(np.array([0.0, 0.0, -pose[2]]), np.r_[m[:2] - pose[:2], 0.0])[:2] for m in moved])
    assert np.all(np.abs(local) <= 0.07 + 1e-9) and local.std(axis=0).min() > 0.02
    np.testing.assert_allclose([m[2] for m in moved], pose[2])  # the heading is kept
    with pytest.raises(ValueError, match="stance_jitter"):
        EXPERTS["pick_and_place"](None, None, None, np.random.default_rng(0), stance_jitter=-0.1)

    plain, jittered = run_expert("pick_and_place", seed=11), run_expert("pick_and_place", seed=11, stance_jitter=0.07)
    assert plain.success and jittered.success, (jittered.stages, jittered.failure)
    assert jittered.steps != plain.steps  # the jittered expert walked somewhere else
