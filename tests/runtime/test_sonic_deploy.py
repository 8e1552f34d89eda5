"""`omega0 deploy sonic` against a fake SONIC on loopback (tests/runtime/sonic_fake.py, written from
SONIC's C++ parsers), and the latent-space rule.

No assertion reads the wall clock by default: the stream's rate is checked by the 10 s test only with
OMEGA0_TIMING_TESTS=1 (on an idle machine)."""

import json
import os
import threading
import time

import numpy as np
import pytest

from omega0.cli import main
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.sonic_deploy import DeployConfig, SonicDeployment
from omega0.runtime.sonic_zmq import (
    DEX3_CLOSED_LEFT,
    SonicProtocolError,
    SonicZmqLink,
    pack_command,
    pack_token,
    parse_endpoint,
    parse_state,
)
from omega0.training import checkpoint as ck

from .conftest import FakeNormStats, ScriptedPolicy
from .sonic_fake import FakeSonic, decode_command, decode_v4, poll_once

SHIPPED_SIM = "src/omega0/sim/assets/policy"


# --------------------------------------------------------------------------- wire format
def test_token_message_parses_as_sonic_parses_it():
    tok = np.linspace(-1, 1, 64)
    msg = pack_token(tok, 7, 0.5 * DEX3_CLOSED_LEFT, -0.5 * DEX3_CLOSED_LEFT)
    assert msg.startswith(b'pose{"v":4,"endian":"le"')
    assert len(msg) == 4 + 1280 + 64 * 4 + 8 + 7 * 4 * 2  # topic, header, f32[1,64], i64[1], 2 x f32[1,7]
    header, bufs = poll_once(msg, "pose")
    assert [(f["name"], f["dtype"], f["shape"]) for f in header["fields"]] == [
        ("token_state", "f32", [1, 64]), ("frame_index", "i64", [1]),
        ("left_hand_joints", "f32", [1, 7]), ("right_hand_joints", "f32", [1, 7])]
    d = decode_v4(header, bufs)
    np.testing.assert_allclose(d["token"], tok, atol=1e-7)
    assert d["frame_index"] == 7
    np.testing.assert_allclose(d["left"], 0.5 * DEX3_CLOSED_LEFT, atol=1e-6)
    assert msg[4 + 1280:4 + 1284] == np.float32(-1.0).tobytes()  # little-endian f32 first


def test_command_message_parses_as_sonic_parses_it():
    header, bufs = poll_once(pack_command(start=False, stop=True), "command")
    assert decode_command(header, bufs) == {"start": False, "stop": True, "planner": False}
    assert [f["dtype"] for f in header["fields"]] == ["u8"] * 3


def test_bad_robot_state_names_the_field():
    import msgpack

    with pytest.raises(SonicProtocolError, match="'body_q' missing"):
        parse_state(b"g1_debug" + msgpack.packb({"body_dq": [0.0] * 29}))
    with pytest.raises(SonicProtocolError, match="'base_quat' needs 4"):
        fake = FakeSonic(publish_state=False)
        try:
            m = msgpack.unpackb(fake.state_message()[8:])
        finally:
            fake.close()
        m["base_quat"] = [1.0, 0.0]
        parse_state(b"g1_debug" + msgpack.packb(m))
    with pytest.raises(SonicProtocolError, match="not msgpack|map"):
        parse_state(b"g1_debug" + b"\xc1garbage")
    with pytest.raises(ValueError, match="port"):
        parse_endpoint("host:notaport", 5556)
    assert parse_endpoint("10.0.0.2", 5556) == ("10.0.0.2", 5556)


# --------------------------------------------------------------------------- loopback runs
class Bench:
    def __init__(self):
        self.fake = FakeSonic()
        self.link = SonicZmqLink(("127.0.0.1", 0), ("127.0.0.1", self.fake.state_port))
        self.fake.connect(self.link.port)
        assert self.fake.wait_for(lambda: self.link.read_state(0.05) is not None)
        time.sleep(0.2)  # the fake's subscriptions reach our publisher

    def deployment(self, policy, **cfg):
        ex = RecedingHorizonExecutor(policy, ExecutorConfig())
        return SonicDeployment(ex, self.link, observe=lambda s: {}, config=DeployConfig(**cfg))

    def stop_seen(self):
        return self.fake.wait_for(lambda: any(c["stop"] for c in self.fake.commands), 5)

    def close(self):
        self.link.close()
        self.fake.close()


@pytest.fixture
def bench():
    b = Bench()
    yield b
    b.close()


def check_stream(fake, sent):
    frames = [t["frame_index"] for t in fake.tokens]
    assert frames == list(range(len(frames))) and len(frames) == sent  # monotone, none lost
    assert all(t["token_shape"] == [1, 64] and t["token_dtype"] == "f32" for t in fake.tokens)
    assert all(np.max(np.abs(t["token"])) <= 1.25 for t in fake.tokens)
    assert all(t["left"] is not None and t["right"] is not None for t in fake.tokens)
    assert not fake.dropped


@pytest.mark.slow
def test_stream_start_tokens_and_stop_at_the_end(bench):
    policy = ScriptedPolicy(norm_stats=FakeNormStats(mean=0.0, std=1.0))
    stats = bench.deployment(policy).run("wipe the table", max_steps=30)
    assert bench.stop_seen()
    fake = bench.fake
    check_stream(fake, stats.tokens)
    assert stats.steps == 30 and stats.tokens > 0 and stats.stopped == "deployment ended"
    start = [c for c in fake.commands if c["start"]]
    assert start and not start[0]["planner"]  # streamed mode: tokens drive SONIC
    stop = [c for c in fake.commands if c["stop"]][0]
    assert stop["after_tokens"] == len(fake.tokens)  # nothing after the stop
    np.testing.assert_allclose(fake.tokens[-1]["left"], 0.5 * DEX3_CLOSED_LEFT, atol=1e-6)  # hands 0.5


@pytest.mark.slow
def test_stalled_policy_holds_then_stops_sonic(bench):
    policy = ScriptedPolicy(norm_stats=FakeNormStats(mean=0.0, std=1.0))
    gate = threading.Event()
    policy.gates[1] = gate  # the second inference hangs until released
    dep = bench.deployment(policy, timeout_s=0.3)
    out = {}
    th = threading.Thread(target=lambda: out.update(stats=dep.run("t", max_steps=100)), daemon=True)
    th.start()
    assert bench.stop_seen()
    gate.set()
    th.join(10)
    stats = out["stats"]
    assert "stalled" in stats.stopped
    fake = bench.fake
    check_stream(fake, stats.tokens)
    stop = [c for c in fake.commands if c["stop"]][0]
    assert stop["after_tokens"] == len(fake.tokens)
    # before the stop, the last token was held: the tail of the stream repeats one value
    tail = [t["token"] for t in fake.tokens[-5:]]
    assert all(np.array_equal(tail[0], t) for t in tail)
    assert stats.steps < 100


@pytest.mark.slow
def test_crashed_policy_stops_sonic(bench):
    class Crashing(ScriptedPolicy):
        def sample_actions(self, *a, **k):
            if self.calls == 1:
                raise RuntimeError("CUDA error: an illegal memory access")
            return super().sample_actions(*a, **k)

    dep = bench.deployment(Crashing(norm_stats=FakeNormStats(mean=0.0, std=1.0)))
    with pytest.raises(RuntimeError, match="illegal memory"):
        dep.run("t", max_steps=100)
    assert bench.stop_seen()
    assert "illegal memory" in dep.streamer.reason
    assert [c for c in bench.fake.commands if c["stop"]][0]["after_tokens"] == len(bench.fake.tokens)


def test_refuses_a_non_dex3_policy(bench):
    with pytest.raises(ValueError, match="Dex3"):
        bench.deployment(ScriptedPolicy(norm_stats=FakeNormStats(embodiment="g1_inspire")))


@pytest.mark.slow
def test_stream_loses_no_frame(bench):
    """Two seconds of stream: every frame arrives, frame_index monotone (no wall-clock assert)."""
    policy = ScriptedPolicy(norm_stats=FakeNormStats(mean=0.0, std=1.0))
    stats = bench.deployment(policy).run("t", max_steps=60)
    assert bench.stop_seen()
    check_stream(bench.fake, stats.tokens)


@pytest.mark.skipif(not os.environ.get("OMEGA0_TIMING_TESTS"),
                    reason="a wall-clock rate: meaningful on an idle machine only (OMEGA0_TIMING_TESTS=1)")
def test_stream_holds_50hz_for_10s_with_no_lost_frame(bench):
    """50 Hz +- 2 % over 10 s, 0 lost frames, as the fake SONIC receives them."""
    policy = ScriptedPolicy(norm_stats=FakeNormStats(mean=0.0, std=1.0))
    stats = bench.deployment(policy).run("t", max_steps=int(10.5 * 30))
    assert bench.stop_seen()
    fake = bench.fake
    check_stream(fake, stats.tokens)
    t = np.array([x["t"] for x in fake.tokens])
    window = t[(t - t[0]) <= 10.0]
    rate = (len(window) - 1) / (window[-1] - window[0])
    gaps = np.diff(t)
    print(f"SONIC stream: {len(t)} tokens, {rate:.3f} Hz over {window[-1] - window[0]:.2f} s, "
          f"gap p50 {1e3 * np.median(gaps):.2f} ms p99 {1e3 * np.percentile(gaps, 99):.2f} ms "
          f"max {1e3 * gaps.max():.2f} ms, lost 0")
    assert abs(rate - 50.0) <= 1.0


# --------------------------------------------------------------------------- latent spaces
def test_shipped_sim_checkpoint_reads_as_the_sim_codec_space():
    space = ck.read_latent_space(SHIPPED_SIM)
    assert space["kind"] == "sim-codec" and space["fingerprint"] == ck.sim_codec_fingerprint()
    ck.check_sim_latent_space(SHIPPED_SIM, None, "eval rollout")  # accepted


def test_deploy_sonic_refuses_a_sim_checkpoint_naming_both_spaces(tmp_path, capsys):
    dec = tmp_path / "model_decoder.onnx"
    dec.write_bytes(b"not really onnx, only hashed")
    rc = main(["deploy", "sonic", "--checkpoint", SHIPPED_SIM, "--zmq", "127.0.0.1:0", "--robot", "127.0.0.1",
               "--sonic-decoder", str(dec), "--task", "t", "--camera", "blank"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "sim-codec:" + ck.sim_codec_fingerprint() in err
    assert "sonic:" + ck.sonic_decoder_fingerprint(dec) in err


def test_sonic_checkpoint_refused_by_eval_rollout_and_other_decoders(tmp_path):
    d = tmp_path / "ckpt"
    d.mkdir()
    (d / "config.json").write_text(json.dumps({"config": {"name": "tiny"}}))
    with pytest.raises(ck.CheckpointError, match="does not record"):
        ck.check_latent_space(d, ck.latent_space("sonic", "ab" * 8), "deploy sonic")
    ck.write_latent_space(d, ck.latent_space("sonic", "ab" * 8))
    with pytest.raises(ck.CheckpointError, match=r"sonic:abab.*sim-codec:"):
        ck.check_sim_latent_space(d, None, "eval rollout")
    with pytest.raises(ck.CheckpointError, match=r"sonic:abab.*sonic:cdcd"):
        ck.check_latent_space(d, ck.latent_space("sonic", "cd" * 8), "deploy sonic")
    ck.check_latent_space(d, ck.latent_space("sonic", "ab" * 8), "deploy sonic")


def test_save_checkpoint_records_the_latent_space(tmp_path, monkeypatch):
    import torch

    def save_model(d):
        (d / "config.json").write_text("{}")

    kw = dict(save_model=save_model, trained={"w": torch.zeros(1)}, ema=None,
              optimizer_state={"state": {}, "param_groups": []}, trainer_state={}, keep_last=3)
    p = ck.save_checkpoint(tmp_path, 1, latent_space=ck.latent_space("sonic", "12" * 8), **kw)
    assert ck.read_latent_space(p) == {"kind": "sonic", "fingerprint": "12" * 8}
    monkeypatch.setenv(ck.LATENT_SPACE_ENV, "sim")
    p = ck.save_checkpoint(tmp_path, 2, **kw)
    assert ck.read_latent_space(p)["fingerprint"] == ck.sim_codec_fingerprint()
    monkeypatch.delenv(ck.LATENT_SPACE_ENV)
    assert ck.read_latent_space(ck.save_checkpoint(tmp_path, 3, **kw))["kind"] == "unknown"
