"""`omega0 train vision`: the masked-patch pretraining learns, and its weights reach the policy."""

from __future__ import annotations

import json

import pytest
import torch

from omega0.data import NormStats
from omega0.training.config import resolve_config
from omega0.training.recipes import build_policy
from omega0.training.vision import VisionSSLConfig, load_vision_init, pretrain_vision


@pytest.fixture(scope="module")
def pretrained(tiny_dataset, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("vision") / "vjepa"
    cfg = VisionSSLConfig(model="tiny", steps=150, batch_size=16, lr=3e-3, frame_stride=1)
    return pretrain_vision([str(tiny_dataset)], out, cfg, progress=False)


@pytest.mark.slow
def test_masked_patch_loss_falls_and_the_result_is_a_vjepa2_dir(pretrained):
    record = json.loads((pretrained / "vision_ssl.json").read_text())
    assert record["loss_last_100"] < 0.9 * record["loss_first_100"]
    from transformers import VJEPA2Model

    assert VJEPA2Model.from_pretrained(str(pretrained), local_files_only=True).config.hidden_size == 32


def test_vision_init_reaches_the_policy_and_its_cache_fingerprint(tiny_dataset, pretrained):
    norm = NormStats.from_dataset(tiny_dataset)
    plain = build_policy(resolve_config("tiny", "stage2"), norm)
    init = build_policy(resolve_config("tiny", "stage2", [f"vision_init={pretrained}"]), norm)
    assert plain.encoder_fingerprints()["image"] != init.encoder_fingerprints()["image"]
    from transformers import VJEPA2Model

    want = VJEPA2Model.from_pretrained(str(pretrained), local_files_only=True).encoder.state_dict()
    for k, v in init.encoders.vjepa.backbone.state_dict().items():
        torch.testing.assert_close(v, want[k], msg=k)
    img = torch.randint(0, 255, (2, 32, 32, 3), dtype=torch.uint8)
    assert not torch.allclose(plain.encoders.image(img), init.encoders.image(img))


def test_a_vision_init_of_another_size_is_refused(pretrained):
    from omega0.models import get_config
    from omega0.models.image_encoders import VJEPAImageEncoder

    enc = VJEPAImageEncoder.build(get_config("sim").encoders.vjepa)
    with pytest.raises(ValueError, match="does not fit"):
        load_vision_init(enc, pretrained)
    with pytest.raises(FileNotFoundError):
        load_vision_init(enc, pretrained.parent / "missing")
