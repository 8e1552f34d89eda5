"""Experts take over mid-episode (DAgger, issue 29 #3): a pick_and_place expert built from a state another
driver left re-plans from it and finishes the task, whether the apple is still on the table, already held or
already in the basket; experts that cannot take over are refused."""

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest

SEED = 0


@pytest.fixture(scope="module")
def codec():
    from omega0.sim.collect import load_codec

    return load_codec()


@pytest.fixture()
def env(codec):
    from omega0.sim.collect import make_env

    e = make_env("pick_and_place", codec=codec, render=False)
    yield e
    e.close()


def _drive(env, driver, obs, until, limit):
    """Step `driver` until `until()` or `limit` steps; -> (obs, steps, info)."""
    info = env.info()
    for k in range(limit):
        if until():
            return obs, k, info
        action = driver(obs)
        if action is None:
            return obs, k, info
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            return obs, k + 1, info
    return obs, limit, info


def _take_over(env, codec, obs, limit=900):
    """A fresh expert built from the current state finishes the episode; -> (info, driver, joint steps)."""
    from omega0.sim.episode import ExpertDriver

    driver = ExpertDriver(env, SEED, codec, takeover=True)
    q0, jumps, info = env.world.joint_positions().copy(), [], env.info()
    for _ in range(limit):
        action = driver(obs)
        if action is None:
            break
        obs, _, term, trunc, info = env.step(action)
        q = env.world.joint_positions()
        jumps.append(float(np.abs(q - q0).max()))
        q0 = q.copy()
        if term or trunc:
            break
    return info, driver, jumps


def _part_way(env, codec, until=None, steps=100):
    from omega0.sim.episode import ExpertDriver

    obs = env.reset(seed=SEED)
    first = ExpertDriver(env, SEED, codec)
    obs, k, _ = _drive(env, first, obs, until or (lambda: False), steps if until is None else 600)
    return obs, k


@pytest.mark.slow
def test_an_expert_takes_over_mid_task_and_succeeds(env, codec):
    obs, _ = _part_way(env, codec, steps=100)  # walking to the table
    assert env.world.held_object("left") is None and env.world.held_object("right") is None
    info, driver, jumps = _take_over(env, codec, obs)
    assert info["success"], (info["stages"], driver.failure)
    assert driver.failure is None
    # The first frames start from the robot as it is: no jump to the stand pose (world joint speed cap 0.33/step).
    assert max(jumps[:15]) < 0.25, jumps[:15]


def test_an_expert_takes_over_with_the_apple_already_grasped(env, codec):
    obs, k = _part_way(env, codec, until=lambda: "apple" in (env.world.held_object("left"),
                                                             env.world.held_object("right")))
    side = env.layout.params["side"]
    assert env.world.held_object(side) == "apple", k
    assert env.stages[0] == 1  # grasped
    info, driver, jumps = _take_over(env, codec, obs)
    assert info["success"], (info["stages"], driver.failure)
    # Straight to the transport: it never walked back to the grasp stance (far fewer steps than a whole episode).
    assert len(jumps) < 250, len(jumps)
    assert max(jumps[:15]) < 0.25


@pytest.mark.slow
def test_an_expert_taking_over_with_the_apple_in_the_basket_relaxes(env, codec):
    from omega0.sim.episode import ExpertDriver, make_task_expert

    obs = env.reset(seed=SEED)
    _, _, info = _drive(env, ExpertDriver(env, SEED, codec), obs, lambda: False, 900)
    assert info["success"]
    expert = make_task_expert(env, SEED, takeover=True)
    frames = 0
    while not expert.done and frames < 400:
        env.world.apply_target(expert.reference(env.world)[0])  # raw tracking: the world alone, no stage logic
        frames += 1
    assert expert.done and expert.failure is None and frames < 200, frames
    assert env.task.check(env.world, env.layout)[2]  # the apple still lies in the basket, released


def test_takeover_is_refused_for_experts_that_cannot_yet(env):
    from omega0.sim.experts import make_expert, takeover_tasks

    assert "pick_and_place" in takeover_tasks()
    env.reset(seed=SEED)
    with pytest.raises(ValueError, match="'wipe_table' expert cannot take over"):
        make_expert("wipe_table", env.world, env.layout, takeover=True)
