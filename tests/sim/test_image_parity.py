"""Image parity: the RGB frames a collected dataset gives back are, bit for bit, the frames the
env rendered live for the same episode, so a policy trains on exactly the images it is shown."""

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest
import torch

from omega0.data.keys import FUTURE_PREFIX, IMAGE_EGO, IMAGE_EXO

torch.set_num_threads(1)

TASK, SEED, STEPS = "pick_and_place", 5, 10
RGB_VIEWS = (IMAGE_EGO, IMAGE_EXO)


@pytest.fixture(scope="module")
def recorded_and_live(tmp_path_factory):
    from omega0.sim.collect import CollectConfig, collect, load_codec, make_env, run_expert_episode

    out = tmp_path_factory.mktemp("parity") / "ds"
    collect(out, CollectConfig(task=TASK, episodes=1, seed=SEED, keep_failed=True, max_steps=STEPS,
                               progress=False, replay_check=False))
    codec = load_codec()
    env = make_env(TASK, codec=codec, max_steps=STEPS, render=True)  # a fresh env: what a policy sees live
    try:
        live = run_expert_episode(env, SEED, codec, max_steps=STEPS).images
    finally:
        env.close()
    return out, live


@pytest.mark.slow
def test_dataset_frames_equal_the_live_render_bit_for_bit(recorded_and_live):
    from omega0.data import OmegaDataset

    out, live = recorded_and_live
    ep = OmegaDataset(out, views=RGB_VIEWS, load_future=False).read_episode(0, keys=list(RGB_VIEWS))
    for key in RGB_VIEWS:
        assert live[key].shape == (STEPS, 96, 96, 3) and live[key].dtype == np.uint8
        assert np.any(live[key][0] != live[key][-1]), f"{key}: frames do not change; the test would be vacuous"
        assert ep[key].dtype == np.uint8
        np.testing.assert_array_equal(ep[key], live[key], err_msg=f"{key}: decoded frames differ from the render")


def test_training_items_see_the_live_frames(recorded_and_live):
    """Random access, as training reads (current frame plus future frames), is exact too."""
    from omega0.data import OmegaDataset

    out, live = recorded_and_live
    ds = OmegaDataset(out, views=RGB_VIEWS, future_frames=3, load_future=True)
    for i in (7, 2, 0):  # out of order: seeking, not only sequential decoding
        item = ds[i]
        for key in RGB_VIEWS:
            np.testing.assert_array_equal(item[key].numpy(), live[key][i])
            np.testing.assert_array_equal(item[FUTURE_PREFIX + key].numpy(),
                                          live[key][np.minimum(np.arange(i + 1, i + 4), STEPS - 1)])
