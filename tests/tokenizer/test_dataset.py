import json

import numpy as np
import pytest

from omega0.data.keys import IMAGE_EGO
from omega0.tokenizer import FastTokenizer, action_chunks, dataset_chunks, fit_from_dataset
from omega0.tokenizer.dataset import load_stats, save_with_stats


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from omega0.data.synth import write_synthetic

    root = tmp_path_factory.mktemp("ds") / "synth"
    return write_synthetic(root, episodes=3, frames=40, image_size=(32, 32), views=(IMAGE_EGO,), has_smpl=False)


def test_action_chunks_pad_by_repeating_the_last_action():
    a = np.arange(5 * 2, dtype=np.float32).reshape(5, 2)
    c = action_chunks(a, horizon=3, stride=2)  # starts 0, 2, 4
    assert c.shape == (3, 3, 2)
    np.testing.assert_array_equal(c[0], a[0:3])
    np.testing.assert_array_equal(c[2], np.stack([a[4]] * 3))
    with pytest.raises(ValueError, match="horizon"):
        action_chunks(a, horizon=0)


def test_fit_from_dataset_normalizes_and_records_the_stats(dataset, tmp_path):
    from omega0.data import DatasetMeta, NormStats

    tok, stats = fit_from_dataset(dataset, horizon=8, vocab_size=512, stride=2)
    assert tok.norm_stats_fingerprint == NormStats.from_dataset(dataset).fingerprint() == stats.fingerprint()
    chunks, _ = dataset_chunks(dataset, 8, stats)
    assert chunks.shape == (DatasetMeta.load(dataset).num_frames, 8, 66)
    # Normalized: latent dims roughly zero-mean, hand dims within [0, 1].
    assert abs(float(chunks[..., :64].mean())) < 0.5 and chunks[..., 64:].min() >= -1e-5
    assert tok.l1(chunks) <= 0.02
    d = save_with_stats(tok, tmp_path / "fast", stats)
    back = FastTokenizer.load(d)
    assert load_stats(d, back).fingerprint() == stats.fingerprint()
    with pytest.raises(ValueError, match="not the ones"):
        save_with_stats(tok, tmp_path / "other", NormStats.from_arrays(np.zeros((4, 49)), np.ones((4, 66)), "g1_dex3"))


def test_cli_fit_then_eval(dataset, tmp_path, capsys):
    from omega0.cli import main

    out = tmp_path / "tok"
    assert main(["tokenizer", "fit", "--dataset", str(dataset), "--out", str(out), "--horizon", "8", "--vocab", "512",
                 "--stride", "3"]) == 0
    assert ((out / "config.json").is_file() and (out / "tokenizer.json").is_file()
            and (out / "norm_stats.json").is_file())
    capsys.readouterr()
    assert main(["tokenizer", "eval", "--tokenizer", str(out), "--dataset", str(dataset), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert report["horizon"] == 8 and report["malformed"] == 0
    assert 0 < report["tokens_per_chunk"] < 8 * 66 and report["l1"] <= 0.02 and report["chunks_per_s"] > 0


def test_fit_from_a_mixture_uses_merged_stats(dataset, tmp_path):
    from omega0.data import NormStats
    from omega0.data.synth import write_synthetic

    other = write_synthetic(tmp_path / "other", episodes=2, frames=30, image_size=(32, 32), views=(IMAGE_EGO,),
                            has_smpl=False, seed=1)
    tok, stats = fit_from_dataset([dataset, other], horizon=8, vocab_size=512, stride=4)
    merged = NormStats.merge([NormStats.from_dataset(dataset), NormStats.from_dataset(other)])
    assert stats.fingerprint() == merged.fingerprint() == tok.norm_stats_fingerprint
