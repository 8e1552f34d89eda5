import json

import numpy as np
import pytest
import torch

from omega0.data import NormStats, OmegaDataset
from omega0.data.keys import ACTION, STATE
from omega0.embodiment import get_embodiment


def _arrays(rng, n, S=49, shift=0.0):
    state = rng.normal(shift, 2.0, (n, S)).astype(np.float32)
    action = np.concatenate([rng.normal(shift, 3.0, (n, 64)), rng.uniform(0.1, 0.9, (n, 2))], 1).astype(np.float32)
    return state, action


def test_schemes_and_exact_inverse(rng):
    state, action = _arrays(rng, 500)
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    s = ns.normalize_state(state)
    a = ns.normalize_action(action)
    assert s.dtype == np.float32 and a.dtype == np.float32
    np.testing.assert_allclose(s.min(0), 0, atol=1e-6)  # state: min-max to [0, 1]
    np.testing.assert_allclose(s.max(0), 1, atol=1e-6)
    np.testing.assert_allclose(a[:, :64].mean(0), 0, atol=1e-5)  # latent: mean-std
    np.testing.assert_allclose(a[:, :64].std(0), 1, atol=1e-4)
    np.testing.assert_allclose(a[:, 64:].min(0), 0, atol=1e-6)  # hands: min-max
    np.testing.assert_allclose(a[:, 64:].max(0), 1, atol=1e-6)
    np.testing.assert_allclose(ns.unnormalize_state(s), state, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(ns.unnormalize_action(a), action, rtol=1e-6, atol=1e-5)
    # float64 input: the inverse is exact to float64 rounding
    a64 = action.astype(np.float64)
    np.testing.assert_allclose(ns.unnormalize_action(ns.normalize_action(a64)), a64, rtol=1e-13, atol=1e-12)


def test_torch_matches_numpy_any_batch_shape(rng):
    state, action = _arrays(rng, 100)
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    chunk = action[:50].reshape(2, 25, 66)
    t = ns.normalize_action(torch.from_numpy(chunk))
    assert isinstance(t, torch.Tensor) and t.dtype == torch.float32 and t.shape == (2, 25, 66)
    np.testing.assert_allclose(t.numpy(), ns.normalize_action(chunk), rtol=1e-6, atol=1e-6)
    back = ns.unnormalize_action(t)
    np.testing.assert_allclose(back.numpy(), chunk, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ns.unnormalize_state(ns.normalize_state(torch.from_numpy(state))).numpy(), state,
                               rtol=1e-5, atol=1e-5)


def test_zero_range_guard(rng):
    state, action = _arrays(rng, 50)
    state[:, 3] = 1.25  # constant joint
    action[:, 10] = -2.0  # constant latent dim
    action[:, 65] = 1.0  # hand never moved
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    s, a = ns.normalize_state(state), ns.normalize_action(action)
    assert np.isfinite(s).all() and np.isfinite(a).all()
    np.testing.assert_array_equal(s[:, 3], 0.0)
    np.testing.assert_array_equal(a[:, 10], 0.0)
    np.testing.assert_array_equal(a[:, 65], 0.0)
    np.testing.assert_array_equal(ns.unnormalize_state(s)[:, 3], 1.25)
    np.testing.assert_array_equal(ns.unnormalize_action(a)[:, 65], 1.0)


def test_merge_equals_stats_of_union(rng):
    parts = [_arrays(rng, n, shift=k) for k, n in enumerate((30, 200, 7))]
    merged = NormStats.merge([NormStats.from_arrays(s, a, "g1_dex3") for s, a in parts])
    union = NormStats.from_arrays(np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]),
                                  "g1_dex3")
    assert merged.state.count == union.state.count == 237
    for m, u in ((merged.state, union.state), (merged.action, union.action)):
        np.testing.assert_allclose(m.mean, u.mean, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(m.std, u.std, rtol=1e-10)
        np.testing.assert_array_equal(m.min, u.min)
        np.testing.assert_array_equal(m.max, u.max)
    np.testing.assert_allclose(
        np.concatenate([p[1] for p in parts]).astype(np.float64).std(0), merged.action.std, rtol=1e-6
    )
    with pytest.raises(ValueError, match="different embodiments"):
        NormStats.merge([merged, NormStats.from_arrays(*_arrays(rng, 10, S=47), "g1_inspire")])


def test_save_load_fingerprint(rng, tmp_path):
    state, action = _arrays(rng, 40)
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    path = tmp_path / "norm_stats.json"
    ns.save(path)
    back = NormStats.load(path)
    assert back == ns and back.fingerprint() == ns.fingerprint() and back.embodiment == "g1_dex3"
    assert len(ns.fingerprint()) == 64
    np.testing.assert_array_equal(back.normalize_action(action), ns.normalize_action(action))
    assert NormStats.from_dict(json.loads(json.dumps(ns.to_dict()))) == ns
    other = NormStats.from_arrays(state * 1.001, action, "g1_dex3")
    assert other.fingerprint() != ns.fingerprint()


def test_mismatches_are_errors(rng, tmp_path):
    state, action = _arrays(rng, 20)
    with pytest.raises(ValueError, match=r"\(N, 47\).*g1_inspire"):
        NormStats.from_arrays(state, action, "g1_inspire")
    ns = NormStats.from_arrays(state, action, "g1_dex3")
    with pytest.raises(ValueError, match="last dimension must be 49"):
        ns.normalize_state(np.zeros((3, 47), np.float32))
    with pytest.raises(ValueError, match="last dimension must be 66"):
        ns.unnormalize_action(torch.zeros(2, 64))
    with pytest.raises(ValueError, match="g1_dex3.*g1_inspire"):
        ns.check_embodiment(get_embodiment("g1_inspire"))
    d = ns.to_dict()
    d["state"]["mean"] = d["state"]["mean"][:47]
    with pytest.raises(ValueError, match="state.mean: expected 49"):
        NormStats.from_dict(d)
    with pytest.raises(FileNotFoundError):
        NormStats.load(tmp_path / "missing.json")


def test_from_dataset_streams_the_frames(tiny_dataset, tiny_episodes):
    ns = NormStats.from_dataset(tiny_dataset)
    ref = NormStats.from_arrays([e[STATE] for e in tiny_episodes], [e[ACTION] for e in tiny_episodes], "g1_dex3")
    np.testing.assert_allclose(ns.action.mean, ref.action.mean, rtol=1e-12)
    np.testing.assert_array_equal(ns.state.max, ref.state.max)
    ds = OmegaDataset(tiny_dataset, horizon=4, norm_stats=ns, load_future=False, views=())
    item = ds[5]
    np.testing.assert_allclose(item[STATE].numpy(), ns.normalize_state(tiny_episodes[0][STATE][5]), rtol=1e-6)
    np.testing.assert_allclose(item[ACTION].numpy(), ns.normalize_action(tiny_episodes[0][ACTION][5:9]), rtol=1e-6)
    inspire = NormStats.from_arrays(*_arrays(np.random.default_rng(1), 10, S=47), "g1_inspire")
    with pytest.raises(ValueError, match="g1_inspire"):
        OmegaDataset(tiny_dataset, norm_stats=inspire)
