"""`omega0 serve policy` limits (issue 31 #2, #7): the step and batch caps are flags, and every numeric
flag is range-checked at parse time with a one-line error, before any checkpoint is loaded."""

from __future__ import annotations

import pytest

from omega0.cli import main


@pytest.fixture
def fake_serving(monkeypatch, tmp_path):
    import omega0.models
    import omega0.runtime.server as server

    seen = {}

    class FakeServer:
        def __init__(self, policy, config):
            seen["config"] = config

        def serve_forever(self):
            pass

    def load(cls, d):
        seen["loaded"] = True
        return object()

    monkeypatch.setattr(server, "PolicyServer", FakeServer)
    monkeypatch.setattr(omega0.models.Omega0Policy, "from_pretrained", classmethod(load))
    monkeypatch.delenv("OMEGA0_API_KEY", raising=False)
    (tmp_path / "ckpt").mkdir()
    return seen, str(tmp_path / "ckpt")


def test_step_and_batch_caps_come_from_the_command_line(fake_serving):
    seen, ckpt = fake_serving
    assert main(["serve", "policy", "--checkpoint", ckpt, "--max-steps", "20", "--max-batch", "2",
                 "--max-request-steps", "40"]) == 0
    cfg = seen["config"]
    assert (cfg.max_steps, cfg.max_batch, cfg.max_request_steps) == (20, 2, 40)
    assert main(["serve", "policy", "--checkpoint", ckpt]) == 0
    assert (seen["config"].max_steps, seen["config"].max_request_steps) == (100, 256)


@pytest.mark.parametrize("flag, value", [
    ("--port", "70000"), ("--port", "-1"), ("--idle-timeout", "nan"), ("--idle-timeout", "-3"),
    ("--idle-timeout", "inf"), ("--max-steps", "0"), ("--max-batch", "0"), ("--max-request-steps", "-1"),
    ("--max-message-mb", "0"), ("--max-message-mb", "nan"), ("--threads", "0"),
])
def test_bad_numbers_are_refused_at_parse_time(fake_serving, capsys, flag, value):
    seen, ckpt = fake_serving
    with pytest.raises(SystemExit) as exit_:
        main(["serve", "policy", "--checkpoint", ckpt, flag, value])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert flag in err and value in err and "checkpoint" not in err.split(":", 2)[-1]
    assert "loaded" not in seen and "config" not in seen
