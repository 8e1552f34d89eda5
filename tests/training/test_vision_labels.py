"""Localization pretraining: labelled frames round-trip, and the head learns a position it can see."""

import numpy as np
import pytest
import torch

from omega0.data.keys import IMAGE_EGO
from omega0.data.object_labels import LabelledFrames, load_labels, save_labels
from omega0.training.vision import VisionSSLConfig, pretrain_vision


def square_frames(n: int, seed: int = 0) -> LabelledFrames:
    """32-px frames with a white square; its centre (and a constant) are the 'object' positions."""
    rng = np.random.default_rng(seed)
    images = np.zeros((n, 32, 32, 3), np.uint8)
    pos = np.zeros((n, 2, 3), np.float32)
    for i in range(n):
        r, c = rng.integers(0, 26, size=2)
        images[i, r:r + 6, c:c + 6] = 255
        pos[i, 0] = (r / 26.0, c / 26.0, 0.5)
        pos[i, 1] = (1.0, 2.0, 3.0)  # never moves: no R² for it
    return LabelledFrames("toy", ["square", "fixed"], {IMAGE_EGO: images}, pos, np.arange(n) // 4)


def test_labels_round_trip_and_refusals(tmp_path):
    frames = square_frames(8)
    save_labels(frames, tmp_path / "f.npz")
    back = load_labels(tmp_path / "f.npz")
    assert back.task == "toy" and back.bodies == ["square", "fixed"]
    np.testing.assert_array_equal(back.images[IMAGE_EGO], frames.images[IMAGE_EGO])
    np.testing.assert_array_equal(back.positions, frames.positions)
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="bad.npz"):
        load_labels(tmp_path / "bad.npz")
    frames.positions[0, 0, 0] = np.nan
    save_labels(frames, tmp_path / "nan.npz")
    with pytest.raises(ValueError, match="non-finite"):
        load_labels(tmp_path / "nan.npz")


@pytest.mark.slow
def test_localization_head_learns_what_it_sees(tmp_path):
    torch.set_num_threads(1)
    save_labels(square_frames(160), tmp_path / "sq.npz")
    cfg = VisionSSLConfig(model="tiny", steps=300, batch_size=32, lr=3e-3, label_val_share=0.2)
    out = pretrain_vision([], tmp_path / "enc", cfg, progress=False, labels=[str(tmp_path / "sq.npz")])
    import json

    rec = json.loads((out / "vision_ssl.json").read_text())["localization"]["toy/ego"]
    assert rec["held_out_frames"] == 32 and rec["frames"] == 128
    assert rec["held_out_r2"] > 0.5, rec  # a random head on random tokens is far below 0
    assert (out / "model.safetensors").exists()


def test_train_vision_needs_some_images(tmp_path):
    with pytest.raises(ValueError, match="--dataset or --labels"):
        pretrain_vision([], tmp_path / "enc", VisionSSLConfig(model="tiny", steps=1), progress=False)
