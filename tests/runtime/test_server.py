import os
import threading
import urllib.request

import msgpack
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from omega0.data.keys import IMAGE_EGO, STATE
from omega0.runtime.client import PolicyClient, RemoteError, RemotePolicy
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.protocol import pack, unpack
from omega0.runtime.server import PolicyServer, ServerConfig

from .conftest import STATE_DIM, ScriptedPolicy, make_real_norm_stats, observation


@pytest.fixture(scope="module")
def server():
    policy = ScriptedPolicy(noise_scale=0.1, norm_stats=make_real_norm_stats())
    srv = PolicyServer(policy, ServerConfig(port=0, max_message_bytes=64 * 1024)).start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server):
    with PolicyClient(server.url) as c:
        yield c


def raw_connect(server):
    ws = connect(server.url, compression=None, proxy=None, max_size=None, legacy=True)
    meta = unpack(ws.recv(timeout=10))
    assert meta["type"] == "metadata"
    return ws


def test_metadata_and_health(server, client):
    meta = client.metadata
    for key in ("embodiment", "action_dim", "state_dim", "horizon", "fps", "views", "norm_stats_hash"):
        assert key in meta
    assert (meta["embodiment"], meta["action_dim"], meta["state_dim"], meta["horizon"]) == ("g1_dex3", 66, 49, 25)
    assert meta["views"] == [IMAGE_EGO]
    assert meta["norm_stats_hash"] == server.policy.norm_stats.fingerprint()
    assert client.norm_stats() == server.policy.norm_stats
    with urllib.request.urlopen(f"http://127.0.0.1:{server.port}/healthz", timeout=5) as r:
        assert r.status == 200 and r.read() == b"ok\n"
    assert server.config.host == "127.0.0.1"


def test_infer_matches_local_and_reports_timing(server, client):
    noise = np.random.default_rng(0).standard_normal((1, 25, 66)).astype(np.float32)
    prefix = np.full((1, 3, 66), 0.25, np.float32)
    obs = observation(5)
    remote = client.infer(obs, prefix=prefix, noise=noise)
    local_obs = {STATE: torch.from_numpy(obs[STATE][None]), IMAGE_EGO: torch.from_numpy(obs[IMAGE_EGO][None])}
    local = server.policy.sample_actions(local_obs, prefix=torch.from_numpy(prefix), noise=torch.from_numpy(noise))
    np.testing.assert_array_equal(remote, local.numpy())
    np.testing.assert_array_equal(remote[0, :3], prefix[0])
    for key in ("decode_ms", "queue_ms", "infer_ms", "server_ms", "roundtrip_ms"):
        assert client.last_timing[key] >= 0


def test_a_client_refuses_a_server_of_another_protocol_version(real_norm_stats):
    """Protocol 2 changed the units of "infer" (normalized state): a version mismatch is an error on
    connect, never a reply in the wrong units."""
    from omega0.runtime.protocol import PROTOCOL_VERSION
    from omega0.runtime.server import policy_metadata

    assert PROTOCOL_VERSION == 2
    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    old = {**policy_metadata(policy), "protocol": 1}
    with PolicyServer(policy, ServerConfig(port=0), metadata=old) as srv:
        with pytest.raises(RemoteError, match="server speaks protocol 1, this client 2"):
            PolicyClient(srv.url)


def test_remote_executor_equals_local_executor(server, client):
    cfg = ExecutorConfig(prefix=3, overlap=3)
    local = RecedingHorizonExecutor(server.policy, cfg, seed=11)
    remote = RecedingHorizonExecutor(RemotePolicy(client), cfg, seed=11)
    local.reset("t")
    remote.reset("t")
    for t in range(20):
        np.testing.assert_array_equal(remote.act(observation(t)), local.act(observation(t)))


@pytest.mark.parametrize(
    "mutate, problem",
    [
        (lambda o: o.update({STATE: np.zeros(48, np.float32)}), "observation.state"),
        (lambda o: o.update({STATE: np.zeros((2, 3, STATE_DIM), np.float32)}), "observation.state"),
        (lambda o: o.update({STATE: np.zeros(STATE_DIM, np.int32)}), "observation.state"),
        (lambda o: o.update({STATE: np.full(STATE_DIM, np.nan, np.float32)}), "NaN"),
        (lambda o: o.pop(IMAGE_EGO), IMAGE_EGO),
        (lambda o: o.update({IMAGE_EGO: np.zeros((8, 8, 3), np.float32)}), "dtype float32, expected uint8"),
        (lambda o: o.update({IMAGE_EGO: np.zeros((8, 8, 4), np.uint8)}), "expected 3"),
        (lambda o: o.update({"task": 3}), "task"),
    ],
)
def test_wrong_observations_get_named_errors(client, mutate, problem):
    obs = observation(0)
    mutate(obs)
    with pytest.raises(RemoteError, match=problem):
        client.request({"type": "infer", "observation": obs})
    assert client.ping() >= 0  # the connection stays usable


def test_malformed_messages(server):
    ws = raw_connect(server)
    for payload, problem in [
        (b"\x00\xff garbage", "msgpack"),
        ("a text frame", "binary"),
        (msgpack.packb([1, 2]), "map"),
        (pack({"type": "fly"}), "unknown message type"),
        (pack({"type": "infer", "id": "x"}), "'id' must be an integer"),
        (pack({"type": "infer", "id": 1, "observation": observation(0), "noise": np.zeros((1, 24, 66), np.float32)}),
         "'noise': shape"),
        (pack({"type": "infer", "id": 2, "observation": observation(0), "steps": 10**9}), "'steps'"),
        (pack({"type": "act", "id": 3, "observation": observation(0)}), "before 'reset'"),
        (pack({"type": "reset", "id": 4, "task": "t", "executor": {"horizon": 3}}), "unknown or fixed"),
        (pack({"type": "reset", "id": 5, "task": "t", "executor": {"execute": 99}}), "execute"),
        (pack({"type": "reset", "id": 6, "task": "t", "executor": {"prefix": 1.5}}), "must be an integer"),
        (pack({"x": b"y" * (65 * 1024)}), "exceeds the limit"),
    ]:
        ws.send(payload)
        reply = unpack(ws.recv(timeout=10))
        assert reply["type"] == "error" and problem in reply["error"], (payload[:40], reply)
    ws.send(pack({"type": "ping", "id": 9}))
    pong = unpack(ws.recv(timeout=10))
    assert pong["type"] == "pong" and pong["id"] == 9 and pong["timing"]["server_ms"] >= 0
    ws.close()


def test_way_oversized_message_closes_only_that_connection(server, client):
    ws = raw_connect(server)
    ws.send(pack({"x": b"y" * (200 * 1024)}))  # > 2x the limit: refused by the WebSocket layer
    with pytest.raises(ConnectionClosed) as err:
        ws.recv(timeout=10)
    assert err.value.rcvd is not None and err.value.rcvd.code == 1009
    assert client.ping() >= 0  # other clients unaffected


def test_api_key(real_norm_stats):
    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    with PolicyServer(policy, ServerConfig(port=0, api_key="s3cret")) as srv:
        with pytest.raises(InvalidStatus) as err:
            PolicyClient(srv.url)
        assert err.value.response.status_code == 401
        with pytest.raises(InvalidStatus):
            PolicyClient(srv.url, api_key="wrong")
        with PolicyClient(srv.url, api_key="s3cret") as c:
            assert c.infer(observation(0)).shape == (1, 25, 66)
        with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz", timeout=5) as r:
            assert r.status == 200


def test_concurrent_clients_have_their_own_episodes(server):
    """Server-side executors per connection: each equals a local executor with its seed."""
    results: dict[int, np.ndarray] = {}
    errors: list[BaseException] = []

    def run(seed):
        try:
            with PolicyClient(server.url) as c:
                c.reset(f"task {seed}", seed=seed, prefix=2)
                results[seed] = np.stack([c.act(observation(t)) for t in range(18)])
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(s,)) for s in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert not errors
    for seed, got in results.items():
        local = RecedingHorizonExecutor(server.policy, ExecutorConfig(prefix=2), seed=seed)
        local.reset("x")
        want = np.stack([local.act(observation(t)) for t in range(18)])
        np.testing.assert_array_equal(got, want)
    assert len(results) == 4 and not np.allclose(results[0], results[1])


messages = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=20)
    | st.binary(max_size=64),
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(st.sampled_from(["type", "id", "observation", "prefix", "noise", "steps", "task",
                                      "__ndarray__", "dtype", "shape", "data", STATE, IMAGE_EGO, "seed",
                                      "executor"]) | st.text(max_size=8), children, max_size=6),
    max_leaves=20,
)
typed = st.fixed_dictionaries({"type": st.sampled_from(["infer", "act", "reset", "ping", "metadata"])}, optional={
    "id": st.integers(-5, 5) | st.text(max_size=3), "observation": messages, "prefix": messages,
    "noise": messages, "steps": messages, "task": messages, "seed": messages, "executor": messages})


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=st.binary(max_size=256) | messages.map(lambda m: msgpack.packb(m, use_bin_type=True))
       | typed.map(lambda m: msgpack.packb(m, use_bin_type=True)))
def test_random_bytes_and_msgpack_never_crash_the_server(server, payload):
    ws = raw_connect(server)
    try:
        ws.send(payload)
        reply = unpack(ws.recv(timeout=10))
        assert reply["type"] in {"error", "pong", "metadata", "reset", "actions", "action"}
        ws.send(pack({"type": "ping", "id": 1}))
        assert unpack(ws.recv(timeout=10))["type"] == "pong"
    finally:
        ws.close()


@pytest.mark.slow
def test_async_executor_against_the_server(real_norm_stats):
    """The robot-side AsyncExecutor over RemotePolicy: inference (60 ms) overlaps execution."""
    import time

    from omega0.runtime.executor import AsyncExecutor

    policy = ScriptedPolicy(norm_stats=real_norm_stats, delays={i: 0.06 for i in range(1, 10)})
    with PolicyServer(policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as c:
        ex = AsyncExecutor(RemotePolicy(c), ExecutorConfig(prefix=None, expected_delay=3), seed=0)
        ex.reset("t")
        for t in range(30):
            assert np.all(np.isfinite(ex.act(observation(t))))
            time.sleep(1 / 30)
        ex.close()
    later = [u for u in ex.updates[1:] if u.arrival_step is not None]
    assert len(later) >= 2 and all(u.skipped >= 1 and not u.dropped for u in later)
    assert all(u.prefix_len == len(p["prefix"][0]) for u, p in zip(ex.updates[1:], policy.log[1:], strict=False))


def test_metadata_lists_every_view_of_an_omni_policy(real_norm_stats):
    from types import SimpleNamespace

    from omega0 import models
    from omega0.data.keys import IMAGE_EXO
    from omega0.runtime.server import policy_metadata

    omni = SimpleNamespace(config=models.get_config("tiny", view_mode="omni"), norm_stats=real_norm_stats)
    views = policy_metadata(omni)["views"]
    assert IMAGE_EGO in views and IMAGE_EXO in views
    ego = SimpleNamespace(config=models.get_config("tiny"), norm_stats=real_norm_stats)
    assert policy_metadata(ego)["views"] == [IMAGE_EGO]


@pytest.mark.parametrize("state, problem", [
    (np.full(STATE_DIM, 1e300, np.float64), "float32 range"),  # finite in float64, inf after the cast
    (np.full(STATE_DIM, np.inf, np.float16), "NaN or inf"),
])
def test_state_is_checked_after_the_float32_cast(client, state, problem):
    obs = observation(0)
    obs[STATE] = state
    with pytest.raises(RemoteError, match=problem):
        client.infer(obs)
    noise = np.full((1, 25, 66), 1e300)
    with pytest.raises(RemoteError, match="'noise' contains values beyond the float32 range"):
        client.request({"type": "infer", "observation": observation(0), "noise": noise})


def test_non_finite_actions_from_the_model_are_an_error_reply(real_norm_stats):
    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    policy.poison[0] = (3, float("nan"))
    with PolicyServer(policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as c:
        with pytest.raises(RemoteError, match="non-finite actions"):
            c.infer(observation(0))
        assert np.all(np.isfinite(c.infer(observation(1))))  # the next call is served normally


@pytest.fixture(scope="module")
def overflowing_server():
    """A policy that overflows float32 on a large state (as normalization inside a model does)."""
    policy = ScriptedPolicy(ramp=1e10, norm_stats=make_real_norm_stats())
    srv = PolicyServer(policy, ServerConfig(port=0)).start()
    yield srv
    srv.stop()


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([1e30, -1e38, 1e300, 3e38]),
       dtype=st.sampled_from([np.float16, np.float32, np.float64]), kind=st.sampled_from(["infer", "act"]))
def test_every_infer_and_act_reply_is_finite_actions_or_an_error(overflowing_server, value, dtype, kind):
    with np.errstate(over="ignore"):
        state = np.full(STATE_DIM, value).astype(dtype)
    obs = {**observation(0), STATE: state}
    with PolicyClient(overflowing_server.url) as c:
        try:
            if kind == "infer":
                out, shape = c.infer(obs), (1, 25, 66)
            else:
                c.reset("t")
                out, shape = c.act(obs), (66,)
        except RemoteError:
            return
        assert out.shape == shape and np.all(np.isfinite(out)), (value, dtype, kind)


def test_oversize_task_strings_are_refused(server, client):
    long_task = "x" * (server.config.max_task_chars + 1)
    with pytest.raises(RemoteError, match="longer than the limit of 4096"):
        client.infer({**observation(0), "task": long_task})
    with pytest.raises(RemoteError, match="'task': 4097 characters"):
        client.reset(long_task)
    assert client.infer({**observation(0), "task": "y" * server.config.max_task_chars}).shape == (1, 25, 66)


@pytest.mark.parametrize("steps", [10**9, -5, 0])
def test_reset_bounds_executor_steps_as_infer_does(client, steps):
    with pytest.raises(RemoteError, match=r"'executor.steps' must be an integer in \[1, 100\]"):
        client.request({"type": "reset", "task": "t", "executor": {"steps": steps}})
    client.request({"type": "reset", "task": "t", "executor": {"steps": 4}})
    assert client.act(observation(0)).shape == (66,)


@pytest.mark.slow
def test_idle_connections_are_closed_and_free_their_slot(real_norm_stats):
    import time

    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    with PolicyServer(policy, ServerConfig(port=0, max_clients=1, idle_timeout_s=0.5)) as srv:
        idle = raw_connect(srv)
        with pytest.raises(InvalidStatus) as err:
            PolicyClient(srv.url)
        assert err.value.response.status_code == 503
        with pytest.raises(ConnectionClosed) as closed:
            idle.recv(timeout=5)
        assert closed.value.rcvd.code == 1001 and "idle" in closed.value.rcvd.reason
        with PolicyClient(srv.url) as c:  # the slot is free again; a busy client is not idle
            for _ in range(4):
                assert c.ping() >= 0
                time.sleep(0.3)


def test_serving_beyond_loopback_without_a_key_warns(real_norm_stats, caplog):
    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    with caplog.at_level("WARNING", logger="omega0.runtime.server"):
        with PolicyServer(policy, ServerConfig(host="127.0.0.1", port=0)):
            pass
        assert not [r for r in caplog.records if "NO API key" in r.getMessage()]
        with PolicyServer(policy, ServerConfig(host="0.0.0.0", port=0)):
            pass
    assert [r for r in caplog.records if r.levelname == "WARNING" and "NO API key" in r.getMessage()]


def _element_bomb(n: int) -> bytes:
    """An "infer" message whose field "x" is a list of n one-byte integers (n bytes of payload)."""
    head = b"\x83" + msgpack.packb("type") + msgpack.packb("infer") + msgpack.packb("id") + msgpack.packb(7)
    return head + msgpack.packb("x") + b"\xdd" + n.to_bytes(4, "big") + b"\x01" * n


def test_an_element_bomb_is_refused_while_health_checks_and_other_clients_are_served(real_norm_stats):
    """Issue 31 #1: 15 MB of 15 million one-byte elements (under the 16 MiB limit) used to be decoded
    on the event loop (23 s stall, +2.1 GB). It is refused by the header walk, off the loop, while
    /healthz, new handshakes and other clients are served."""
    import time

    def rss_mb() -> float:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    bomb = _element_bomb(15_000_000)
    assert len(bomb) < 16 * 2**20
    rss = [rss_mb()]
    with PolicyServer(policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as honest:
        hostile = raw_connect(srv)
        replies: list = []
        sender = threading.Thread(target=lambda: (hostile.send(bomb), replies.append(unpack(hostile.recv(60)))))
        sender.start()
        health_ms = []
        while sender.is_alive() or not health_ms:
            t0 = time.perf_counter()
            with urllib.request.urlopen(f"http://127.0.0.1:{srv.port}/healthz", timeout=30) as r:
                assert r.read() == b"ok\n"
            health_ms.append(1e3 * (time.perf_counter() - t0))
            rss.append(rss_mb())
            assert honest.ping() >= 0
        sender.join(60)
        with PolicyClient(srv.url) as fresh:  # handshakes work after it
            assert fresh.infer(observation(0)).shape == (1, 25, 66)
        hostile.close()
    grown_mb = max(rss) - rss[0]
    print(f"element bomb: /healthz max {max(health_ms):.1f} ms over {len(health_ms)} checks; "
          f"peak RSS +{grown_mb:.0f} MB")
    assert replies and replies[0]["type"] == "error" and "exceeds the limit of 10000 msgpack objects" in \
        replies[0]["error"] and replies[0]["id"] is None
    assert grown_mb < 200  # the 15 MB frame itself is held a few times, never 15 million objects


def test_one_request_cannot_hold_the_worker_beyond_the_step_caps(real_norm_stats):
    """Issue 31 #2: steps x batch is capped per request (steps=1000 at batch 8 held the worker 14.5 s),
    the default step cap is 100 and the caps are command-line flags of `omega0 serve policy`."""
    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    batch8 = {STATE: np.zeros((8, STATE_DIM), np.float32), IMAGE_EGO: np.zeros((8, 8, 8, 3), np.uint8),
              "task": "t"}
    with PolicyServer(policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as c:
        assert c.metadata["max_steps"] == 100 and c.metadata["max_request_steps"] == 256
        with pytest.raises(RemoteError, match=r"'steps' must be an integer in \[1, 100\].*--max-steps"):
            c.infer(observation(0), steps=1000)
        with pytest.raises(RemoteError, match=r"'steps' 100 x batch 8 = 800 exceeds .* 256 .*--max-request-steps"):
            c.infer(batch8, steps=100)
        assert c.infer(batch8, steps=32).shape == (8, 25, 66)
        assert c.infer(observation(0), steps=100).shape == (1, 25, 66)
    assert [e["steps"] for e in policy.log] == [32, 100]  # the refused ones never reached the policy
    with PolicyServer(policy, ServerConfig(port=0, max_steps=5, max_request_steps=5)) as srv:
        with PolicyClient(srv.url) as c, pytest.raises(RemoteError, match=r"\[1, 5\]"):
            c.infer(observation(0), steps=6)
    with pytest.raises(ValueError, match="max_request_steps must be an integer >= 1"):
        ServerConfig(max_request_steps=0)


def test_requests_of_two_clients_alternate_on_the_worker(real_norm_stats):
    """Fair scheduling: a client sending back-to-back requests gets one in the worker's queue at a
    time, so another client's request runs after at most one of them."""
    policy = ScriptedPolicy(norm_stats=real_norm_stats, delays={i: 0.05 for i in range(40)})
    stop = threading.Event()
    with PolicyServer(policy, ServerConfig(port=0)) as srv:
        def flood():
            with PolicyClient(srv.url) as c:
                while not stop.is_set():
                    c.infer(observation(1000))
        th = threading.Thread(target=flood)
        th.start()
        try:
            with PolicyClient(srv.url) as honest:
                while not any(e["t0"] == 1000 for e in policy.log):
                    honest.ping()
                for t in range(3):
                    before = len(policy.log)
                    honest.infer(observation(t))
                    mine = next(i for i, e in enumerate(policy.log) if e["t0"] == t)
                    assert mine - before <= 1, [e["t0"] for e in policy.log]
        finally:
            stop.set()
            th.join(30)


def test_duplicate_key_headers_and_a_client_of_another_protocol_are_refused(real_norm_stats):
    """Issue 31 #7: two X-API-Key headers were an HTTP 500; the client's `protocol` field was ignored."""
    from omega0.runtime.protocol import PROTOCOL_VERSION

    policy = ScriptedPolicy(norm_stats=real_norm_stats)
    with PolicyServer(policy, ServerConfig(port=0, api_key="k")) as srv:
        for headers in ([("X-API-Key", "k"), ("X-API-Key", "k")],
                        [("Authorization", "Bearer k"), ("Authorization", "Bearer x")]):
            with pytest.raises(InvalidStatus) as err:
                connect(srv.url, additional_headers=headers, proxy=None, open_timeout=10)
            assert err.value.response.status_code == 400
        with PolicyClient(srv.url, api_key="k") as c:
            with pytest.raises(RemoteError, match=f"client speaks protocol 1, this server {PROTOCOL_VERSION}"):
                c.request({"type": "ping", "protocol": 1})
            assert c.ping() >= 0


def test_a_safety_stop_in_an_act_session_is_a_clear_reply_and_reset_recovers(real_norm_stats):
    """Issue 31 #7: an 'act' whose state overflows the policy (3e38) answered "internal error:
    SafetyStop" and the session stayed stuck; now the reply says what happened and what to do."""
    policy = ScriptedPolicy(ramp=1e10, norm_stats=real_norm_stats)  # overflows float32 on a large state
    with PolicyServer(policy, ServerConfig(port=0)) as srv, PolicyClient(srv.url) as c:
        c.reset("t")
        with pytest.raises(RemoteError) as err:
            for _ in range(40):
                c.act({**observation(0), STATE: np.full(STATE_DIM, 3e38, np.float32)})
        assert "internal error" not in str(err.value)
        assert "safety stop" in str(err.value) and "send 'reset'" in str(err.value)
        with pytest.raises(RemoteError, match="ended by the safety guard.*send 'reset'"):
            c.act(observation(0))
        c.reset("t")
        policy.ramp = 0.01
        assert np.all(np.isfinite(c.act(observation(0))))
