"""`omega0 serve policy` exposure rules: no key beyond loopback needs --insecure; the key can come from a
file or the environment instead of the command line (issue 15 #12)."""

from __future__ import annotations

import logging

import pytest

from omega0.cli import main


@pytest.fixture
def fake_serving(monkeypatch, tmp_path):
    """Load nothing and serve nothing: record the ServerConfig `omega0 serve policy` would use."""
    import omega0.models
    import omega0.runtime.server as server

    seen = {}

    class FakeServer:
        def __init__(self, policy, config):
            seen["config"] = config

        def serve_forever(self):
            pass

    monkeypatch.setattr(server, "PolicyServer", FakeServer)
    monkeypatch.setattr(omega0.models.Omega0Policy, "from_pretrained", classmethod(lambda cls, d: object()))
    monkeypatch.delenv("OMEGA0_API_KEY", raising=False)
    (tmp_path / "ckpt").mkdir()
    return seen, str(tmp_path / "ckpt")


def test_no_key_beyond_loopback_needs_insecure(fake_serving, capsys, caplog):
    seen, ckpt = fake_serving
    assert main(["serve", "policy", "--checkpoint", ckpt, "--host", "0.0.0.0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--insecure" in err and "OMEGA0_API_KEY" in err
    assert "config" not in seen  # refused before anything was loaded or bound
    with caplog.at_level(logging.WARNING):
        assert main(["serve", "policy", "--checkpoint", ckpt, "--host", "0.0.0.0", "--insecure"]) == 0
    assert seen["config"].api_key is None and "WITHOUT an API key" in caplog.text
    assert main(["serve", "policy", "--checkpoint", ckpt]) == 0  # loopback without a key: fine
    assert main(["serve", "policy", "--checkpoint", ckpt, "--host", "localhost"]) == 0


def test_key_from_file_or_environment(fake_serving, tmp_path, monkeypatch, capsys, caplog):
    seen, ckpt = fake_serving
    key_file = tmp_path / "key"
    key_file.write_text("s3cret-key\n")
    key_file.chmod(0o600)
    assert main(["serve", "policy", "--checkpoint", ckpt, "--host", "0.0.0.0", "--api-key-file", str(key_file)]) == 0
    assert seen["config"].api_key == "s3cret-key"
    monkeypatch.setenv("OMEGA0_API_KEY", "from-env")
    assert main(["serve", "policy", "--checkpoint", ckpt, "--host", "0.0.0.0"]) == 0
    assert seen["config"].api_key == "from-env"
    with caplog.at_level(logging.WARNING):
        assert main(["serve", "policy", "--checkpoint", ckpt, "--api-key", "on-the-command-line"]) == 0
    assert seen["config"].api_key == "on-the-command-line" and "visible" in caplog.text
    # bad key files are one line each
    (tmp_path / "empty").write_text("\n")
    for path, says in ((tmp_path / "empty", "is empty"), (tmp_path / "missing", "cannot read")):
        assert main(["serve", "policy", "--checkpoint", ckpt, "--api-key-file", str(path)]) == 2
        err = capsys.readouterr().err
        assert says in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as e:  # one key source at a time
        main(["serve", "policy", "--checkpoint", ckpt, "--api-key", "a", "--api-key-file", str(key_file)])
    assert e.value.code == 2


def test_idle_timeout_flag(fake_serving):
    seen, ckpt = fake_serving
    assert main(["serve", "policy", "--checkpoint", ckpt, "--idle-timeout", "0"]) == 0
    assert seen["config"].idle_timeout_s is None
    assert main(["serve", "policy", "--checkpoint", ckpt, "--idle-timeout", "12"]) == 0
    assert seen["config"].idle_timeout_s == 12


def test_truncated_weights_are_one_line(tmp_path, monkeypatch, capsys):
    """`omega0 serve policy` on a checkpoint whose model.safetensors was cut short (issue 15 #9)."""
    import torch

    from omega0 import models

    from .conftest import make_real_norm_stats

    torch.set_num_threads(1)
    import omega0.runtime.server as server

    monkeypatch.setattr(server, "PolicyServer", lambda policy, config: pytest.fail("served a broken checkpoint"))
    policy = models.Omega0Policy(models.get_config("tiny"), make_real_norm_stats("g1_dex3"))
    policy.save_pretrained(tmp_path / "ckpt")
    weights = tmp_path / "ckpt" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])
    assert main(["serve", "policy", "--checkpoint", str(tmp_path / "ckpt")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith("omega0 serve policy: ") and err.count("\n") == 1
