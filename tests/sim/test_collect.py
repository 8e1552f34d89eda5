"""Recording through the latent controller: one short episode becomes a dataset that validates."""

import mujoco  # noqa: F401 (pinned in the sim extra: missing, it fails)
import numpy as np
import pytest

from omega0.data.keys import ACTION, DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE

TASK = "pick_and_place"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from omega0.sim.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("collect") / "ds"
    cfg = CollectConfig(task=TASK, episodes=1, seed=3, keep_failed=True, max_steps=12, progress=False)
    return out, collect(out, cfg)


def test_collected_episode_validates_and_has_the_omega_home_layout(dataset):
    from omega0.data import DatasetMeta, OmegaDataset
    from omega0.data.validate import validate_dataset

    out, summary = dataset
    assert summary["attempted"] == 1 and summary["kept"] == 1 and summary["frames"] == 12
    rep = validate_dataset(out)
    assert rep.ok, rep.format()
    meta = DatasetMeta.load(out)
    assert meta.fps == 30 and meta.embodiment.name == "g1_dex3" and not meta.has_smpl
    assert set(meta.views) == {IMAGE_EGO, IMAGE_EXO, DEPTH_EXO}
    ep = OmegaDataset(out, views=tuple(meta.views), load_future=False).read_episode(0)
    assert ep[STATE].shape == (12, 49) and ep[ACTION].shape == (12, 66)
    assert ep[IMAGE_EGO].shape == (12, 96, 96, 3) and ep[DEPTH_EXO].shape[:3] == (12, 96, 96)
    assert ep["stages"]["names"] and len(ep["stages"]["completed"]) == len(ep["stages"]["names"])
    assert "apple" in ep["task"]


def test_recorded_actions_are_codec_latents_that_replay_the_recorded_states(dataset):
    """The action is [latent on the FSQ grid, hand]; driving the env with it reproduces the states."""
    from omega0.data import OmegaDataset
    from omega0.sim.collect import load_codec, make_env

    out, _ = dataset
    ep = OmegaDataset(out, views=(IMAGE_EGO,), load_future=False).read_episode(0, keys=[STATE, ACTION])
    latent, hand = ep[ACTION][:, :64], ep[ACTION][:, 64:]
    assert np.all(np.abs(latent) <= 1.0 + 1e-6)
    assert np.allclose(latent, np.round((latent + 1) * 15.5) / 15.5 - 1, atol=1e-5)  # 32-level grid
    assert np.all((hand >= 0) & (hand <= 1))
    codec = load_codec()
    env = make_env(TASK, codec=codec, render=False)
    try:
        obs = env.reset(seed=3)
        states = [obs[STATE]]
        for a in ep[ACTION][:-1]:
            obs, *_ = env.step(a)
            states.append(obs[STATE])
    finally:
        env.close()
    np.testing.assert_allclose(np.stack(states), ep[STATE], atol=1e-5)


def test_merge_appends_episodes_in_order(dataset, tmp_path):
    from omega0.data import DatasetMeta
    from omega0.data.merge import merge_datasets

    out, _ = dataset
    n = merge_datasets(tmp_path / "merged", [out, out], progress=False)
    meta = DatasetMeta.load(tmp_path / "merged")
    assert n == 2 and meta.num_episodes == 2 and meta.num_frames == 24
    with pytest.raises(FileExistsError):
        merge_datasets(tmp_path / "merged", [out])


def test_action_noise_perturbs_what_runs_and_records_the_clean_corrective_latent():
    """DART-style collection: states leave the expert's path, labels are the expert's own latents."""
    import numpy as np

    from omega0.sim.collect import load_codec, make_env, run_expert_episode

    codec = load_codec()
    env = make_env("pick_and_place", codec=codec, render=False)
    try:
        clean = run_expert_episode(env, 3, codec, record_images=False, max_steps=40)
        noisy = run_expert_episode(env, 3, codec, record_images=False, max_steps=40, action_noise=0.08)
        again = run_expert_episode(env, 3, codec, record_images=False, max_steps=40, action_noise=0.08)
    finally:
        env.close()
    np.testing.assert_array_equal(noisy.states, again.states)  # seeded by the episode's seed
    assert np.abs(noisy.states[-1] - clean.states[-1]).max() > 1e-3  # the executed motion was perturbed
    # the recorded latent is what the codec encodes for the (perturbed) state: clean, not noisy
    for t in (5, 20, 39):
        want = codec.encode_numpy(noisy.windows[t], noisy.proprios[t])
        np.testing.assert_allclose(noisy.actions[t, :64], want, atol=1e-6)
