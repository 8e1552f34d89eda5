import pytest
import torch

from omega0.models.image_encoders import VJEPAImageEncoder, WanImageEncoder, WanVideoEncoder
from omega0.models.prefix_adapter import VLMPrefix, VLMPrefixConfig
from omega0.models.text_encoder import T5TextEncoder


def test_from_pretrained_names_the_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        VJEPAImageEncoder.from_pretrained(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="'config.json'"):
        VJEPAImageEncoder.from_pretrained(tmp_path)
    (tmp_path / "config.json").write_text("{}")
    with pytest.raises(FileNotFoundError, match="'model.safetensors'"):
        T5TextEncoder.from_pretrained(tmp_path)
    with pytest.raises(FileNotFoundError, match="diffusion_pytorch_model.safetensors"):
        WanVideoEncoder.from_pretrained(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"")
    with pytest.raises(FileNotFoundError, match="'tokenizer.json' or 'spiece.model'"):
        T5TextEncoder.from_pretrained(tmp_path)


def test_vjepa_tokens_and_frozen():
    torch.manual_seed(0)
    enc = VJEPAImageEncoder.tiny()
    out = enc(torch.randint(0, 256, (2, 48, 40, 3), dtype=torch.uint8))  # any size: resized to the crop
    assert out.shape == (2, 4, 32) and enc.grid == (2, 2)
    assert not any(p.requires_grad for p in enc.parameters())
    enc.train()
    assert not enc.backbone.training
    depth = enc(torch.randint(0, 5000, (2, 32, 32), dtype=torch.int32))
    assert depth.shape == (2, 4, 32)


def test_t5_caches_per_instruction_and_pads():
    torch.manual_seed(0)
    enc = T5TextEncoder.tiny()
    calls = []
    enc.model.register_forward_hook(lambda *a: calls.append(1))
    f, m = enc(["pick the apple", "wipe"])
    assert f.shape[0] == 2 and m[0].sum() == len("pick the apple") + 1 and m[1].sum() == len("wipe") + 1
    assert not f[1, ~m[1]].any()
    f2, _ = enc(["wipe", "pick the apple"])
    assert len(calls) == 2  # both served from the cache
    assert torch.equal(f2[1, : m[0].sum()], f[0, : m[0].sum()])


def test_wan_future_window_mapping_drops_the_anchor_latent():
    torch.manual_seed(0)
    wan = WanVideoEncoder.tiny()
    cur = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    fut = torch.randint(0, 256, (2, 8, 32, 32, 3), dtype=torch.uint8)
    pad = torch.zeros(2, 8, dtype=torch.bool)
    pad[1, 6:] = True  # example 1 ends after frame t+6
    z, mask = wan.encode_future(cur, fut, pad)
    assert z.shape == (2, 16, 2, 4, 4)
    assert mask.tolist() == [[True, True], [True, False]]
    full = wan.encode_frames(torch.cat([cur[:, None], fut], 1))
    assert full.shape[2] == 3 and torch.allclose(full[:, :, 1:], z)
    # causal: latent 1 (frames t+1..t+4) does not see frames t+5..t+8
    fut2 = fut.clone()
    fut2[:, 4:] = 0
    z2, _ = wan.encode_future(cur, fut2)
    assert torch.allclose(z2[:, :, 0], z[:, :, 0], atol=1e-5) and not torch.allclose(z2[:, :, 1], z[:, :, 1])
    with pytest.raises(ValueError, match="multiple of"):
        wan.encode_future(cur, fut[:, :6])


def test_wan_as_current_image_encoder():
    torch.manual_seed(0)
    img = WanImageEncoder(WanVideoEncoder.tiny())
    out = img(torch.randint(0, 256, (3, 32, 32, 3), dtype=torch.uint8))
    assert out.shape == (3, 16, 16) and img.grid == (4, 4)


def test_vlm_adapter_accepts_any_module_with_features_and_checks_it():
    class Stand(torch.nn.Module):
        feature_dim, num_prefix_tokens = 12, 3

        def features(self, view, images, instructions):
            return torch.ones(len(instructions), 3, 12) * view[:, None, None]

    vlm = VLMPrefix.build(VLMPrefixConfig(source="external"), Stand())
    out = vlm(torch.tensor([1, 2]), torch.zeros(2, 8, 8, 3, dtype=torch.uint8), ["a", "b"])
    assert out.shape == (2, 3, 12) and vlm.dim == 12 and out[1].eq(2).all()
    with pytest.raises(TypeError, match="features"):
        VLMPrefix.build(VLMPrefixConfig(source="external"), torch.nn.Linear(2, 2))
    with pytest.raises(ValueError, match="needs the module"):
        VLMPrefix.build(VLMPrefixConfig(source="external"))
    with pytest.raises(ValueError, match="did you mean"):
        VLMPrefixConfig(source="standinn")
    tiny = VLMPrefix.tiny()
    assert tiny(torch.tensor([0]), torch.zeros(1, 16, 16, 3, dtype=torch.uint8), ["x"]).shape == (1, 4, 32)


def test_fingerprints_change_with_weights():
    torch.manual_seed(0)
    a = VJEPAImageEncoder.tiny()
    torch.manual_seed(0)
    b = VJEPAImageEncoder.tiny()
    assert a.fingerprint() == b.fingerprint()
    with torch.no_grad():
        next(b.backbone.parameters()).add_(1e-3)
    assert a.fingerprint() != b.fingerprint()


@pytest.mark.slow
def test_fingerprints_are_stable_across_processes():
    """Cache invalidation compares fingerprints written by another process (hash seed differs)."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, torch\n"
        "from omega0.data.normalize import NormStats\n"
        "from omega0.models import Omega0Policy, get_config\n"
        "rng = np.random.default_rng(0)\n"
        "ns = NormStats.from_arrays(rng.normal(size=(20, 49)).astype(np.float32),"
        " rng.normal(size=(20, 66)).astype(np.float32), 'g1_dex3')\n"
        "torch.manual_seed(0)\n"
        "print(sorted(Omega0Policy(get_config('tiny'), ns).encoder_fingerprints().items()))\n"
    )
    seed = "2" if os.environ.get("PYTHONHASHSEED") == "1" else "1"
    env = {**os.environ, "PYTHONHASHSEED": seed}
    other = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    here = {}
    exec(code.replace("print(", "here['fp'] = ("), {"here": here})
    assert other.strip() == str(here["fp"]) and "future" in other


def test_text_cache_filled_under_inference_mode_is_usable_for_training():
    torch.manual_seed(0)
    enc = T5TextEncoder.tiny()
    with torch.inference_mode():
        enc(["wipe the table"])
    f, _ = enc(["wipe the table"])
    w = torch.nn.Parameter(torch.ones(f.shape[-1]))
    (f * w).sum().backward()  # would raise if the cached tensor were still an inference tensor
    assert w.grad is not None
