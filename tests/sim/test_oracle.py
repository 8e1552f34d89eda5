"""The perception oracle: a state that also carries the task objects' positions (diagnostic only)."""

import numpy as np
import pytest

from omega0.data.keys import STATE
from omega0.embodiment import get_embodiment
from omega0.sim.collect import make_env
from omega0.sim.object_labels import heading_frame_positions, object_bodies


def test_oracle_embodiment_layout():
    base, oracle = get_embodiment("g1_dex3"), get_embodiment("g1_dex3_oracle")
    assert oracle.state_dim == base.state_dim + 18
    assert oracle.state_slices()["privileged_objects"] == slice(base.state_dim, oracle.state_dim)
    assert oracle.state_names()[base.state_dim:base.state_dim + 3] == ["object0_x", "object0_y", "object0_z"]
    assert "privileged_objects" not in base.state_slices()


def test_oracle_state_is_the_robot_state_then_the_objects():
    env = make_env("pick_and_place", render=False, embodiment="g1_dex3_oracle")
    plain = make_env("pick_and_place", render=False)
    try:
        obs, ref = env.reset(seed=7001), plain.reset(seed=7001)
        state = obs[STATE]
        assert state.shape == (67,) and ref[STATE].shape == (49,)
        np.testing.assert_array_equal(state[:49], ref[STATE])
        bodies = object_bodies(env.layout)  # table, apple, basket, distractor
        want = heading_frame_positions(env.world, bodies).ravel()
        np.testing.assert_allclose(state[49:49 + want.size], want, atol=1e-6)
        np.testing.assert_array_equal(state[49 + want.size:], 0.0)  # padded to 6 objects
    finally:
        env.close()
        plain.close()


def test_make_env_refuses_another_robot():
    with pytest.raises(ValueError, match="g1_inspire"):
        make_env("pick_and_place", render=False, embodiment="g1_inspire")
