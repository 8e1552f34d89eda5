"""The Gymnasium environments: registration, spaces, check_env for every task, seeds, AsyncVectorEnv."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import omega0.sim.gym as og
from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.sim.tasks import TASKS

# The raw state has no natural bounds: check_env's two warnings about an infinite Box are expected.
_EXPECTED_WARNINGS = ("Box observation space minimum value is -infinity",
                      "Box observation space maximum value is infinity")


def test_every_task_is_registered():
    assert set(og.ENV_IDS) == set(TASKS)
    assert og.ENV_IDS["pick_and_place"] == "omega0/PickAndPlace-v0"
    for eid in og.ENV_IDS.values():
        assert eid in gymnasium.registry
    assert og.register_envs() == list(og.ENV_IDS.values())  # idempotent


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_check_env(task):
    env = gymnasium.make(og.ENV_IDS[task], render_mode="rgb_array", max_steps=50)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in _EXPECTED_WARNINGS)]
        assert not unexpected, unexpected
    finally:
        env.close()


def test_spaces_step_and_info():
    env = gymnasium.make("omega0/PickAndPlace-v0", render_mode="rgb_array", max_steps=3)
    try:
        space = env.observation_space
        assert set(space.spaces) == {IMAGE_EGO, IMAGE_EXO, DEPTH_EXO, STATE, TASK}
        assert space[IMAGE_EGO].shape == (96, 96, 3) and space[IMAGE_EGO].dtype == np.uint8
        assert space[DEPTH_EXO].shape == (96, 96) and space[DEPTH_EXO].dtype == np.uint16
        assert space[STATE].shape == (49,) and isinstance(space[TASK], gymnasium.spaces.Text)
        low, high = env.action_space.low, env.action_space.high
        assert env.action_space.shape == (66,) and env.action_space.dtype == np.float32
        assert np.all(low[:64] == -1) and np.all(high[:64] == 1) and np.all(low[64:] == 0) and np.all(high[64:] == 1)
        obs, info = env.reset(seed=3)
        assert obs[TASK].startswith("Pick up the apple") and space.contains(obs)
        assert info["stages"] == [0] * len(TASKS["pick_and_place"].stages) and info["seed"] == 3
        assert len(info["stage_names"]) == len(info["stages"])
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (96, 3 * 96, 3)
        action = np.zeros(66, np.float32)
        for step in range(1, 4):
            obs, reward, terminated, truncated, info = env.step(action)
            assert info["steps"] == step and not terminated
        assert truncated  # max_steps=3: the time limit, as HouseholdEnv
    finally:
        env.close()


@pytest.mark.slow
def test_same_seed_same_layout_and_module_form():
    # "module:id" imports omega0.sim.gym itself (gymnasium 1.x loads no plugin entry points)
    a = gymnasium.make("omega0.sim.gym:omega0/WipeTable-v0")
    b = gymnasium.make("omega0/WipeTable-v0")
    try:
        oa, _ = a.reset(seed=11)
        ob, _ = b.reset(seed=11)
        assert a.unwrapped.household.layout.to_json() == b.unwrapped.household.layout.to_json()
        for key in (IMAGE_EGO, DEPTH_EXO, STATE):
            np.testing.assert_array_equal(oa[key], ob[key])
        oc, _ = b.reset(seed=12)
        assert a.unwrapped.household.layout.to_json() != b.unwrapped.household.layout.to_json()
        # unseeded resets after a seeded one follow the env's generator: reproducible
        a.reset(seed=5)
        b.reset(seed=5)
        a.reset()
        b.reset()
        assert a.unwrapped.household.seed == b.unwrapped.household.seed
    finally:
        a.close()
        b.close()


@pytest.mark.slow
def test_async_vector_env_of_two():
    envs = gymnasium.vector.AsyncVectorEnv([og.make_env_fn("pick_and_place", max_steps=4)] * 2, context="spawn")
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs[STATE].shape == (2, 49) and obs[IMAGE_EGO].shape == (2, 96, 96, 3)
        assert len(obs[TASK]) == 2 and all(t.startswith("Pick up") for t in obs[TASK])
        actions = np.zeros((2, 66), np.float32)
        actions[:, 64:] = 0.5
        for _ in range(4):
            obs, reward, terminated, truncated, info = envs.step(actions)
        assert reward.shape == (2,) and truncated.all()
        assert info["stages"].shape[0] == 2
    finally:
        envs.close()
