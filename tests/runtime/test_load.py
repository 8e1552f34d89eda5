"""A load test of the policy server (issue 31, "Hardening II"): one hostile client beside honest ones.

The hostile client runs in its own process (as a real one would) and, while switched on, sends
without pause a rotation of what the hardening refuses: element bombs (a frame of ~1.5 million
one-byte integers under the byte limit), frames over the byte limit (an error reply) and over twice
it (the connection is closed; it reconnects), frames nested too deeply, and random bytes. Two honest
clients send "infer" requests to the stand-in policy of the server tests.

The bound: the honest clients' p99 latency with the hostile client on stays within 2x of the p99
without it, measured in the same run. To be robust on a machine busy with other work, the test
alternates unloaded and loaded blocks (U L U L ...) so that a change in the machine's background load
hits both, takes the p99 of each block, and compares the median of the loaded blocks' p99 to the
median of the unloaded ones'; it is not a loosened bound. The hostile process runs at nice 19: the
CPU it spends making its traffic (masking megabytes per frame) would be another machine's, and on a
2-core machine it would otherwise be measured as the server's slowness. HOSTILE_FRAMES=0,3 (indices
into its rotation) narrows the attack when looking into a regression.

That latency ratio with the stand-in policy is opt-in (OMEGA0_TIMING_TESTS=1): beside a training run on
a 2-core machine it measured 2.2x. The same bound runs in CI with every honest call timed by a 20 ms sleep
(`test_a_hostile_client_does_not_double_the_p99_latency_of_sleep_timed_calls`, 5 + 5 blocks): a busy
machine does not lengthen a sleep, so what it measures is the server's own delay of honest requests while
it refuses the hostile frames (1.04-1.17x beside a training run). The property it stands for, one
client cannot starve the others, is also checked in CI by
`test_a_pipelining_hostile_client_gets_one_turn_at_a_time`, without depending on CPU load: the
policy's inference time is a sleep proportional to steps x batch (so a loaded machine adds only
scheduling noise of milliseconds), the hostile client pipelines many maximal requests on one
connection (and asks for more than the caps allow), and the assertions are on the order of the
worker's calls (at most one hostile call between an honest request's sending and its start) and on
waits of at most one capped hostile call plus a generous margin, far below what a server without
per-connection turns would make them wait (the rest of the pipeline).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch

from omega0.data.keys import IMAGE_EGO, STATE, TASK
from omega0.embodiment import ACTION_DIM
from omega0.runtime.client import PolicyClient
from omega0.runtime.protocol import PROTOCOL_VERSION, pack, unpack
from omega0.runtime.server import PolicyServer, ServerConfig

from .conftest import STATE_DIM, ScriptedPolicy, make_real_norm_stats, observation

MAX_BYTES = 2 * 2**20
BLOCKS = 6  # of each kind, alternating
REQUESTS = 100  # per honest client and block
HONEST = 2

HOSTILE_SCRIPT = r"""
import os, sys, threading
from websockets.sync.client import connect

url, max_bytes = sys.argv[1], int(sys.argv[2])
on = threading.Event()
done = threading.Event()


def control():
    for line in sys.stdin:
        {"on": on.set, "off": on.clear}.get(line.strip(), done.set)()
    done.set()
    on.set()


def bomb(n):
    head = b"\x83\xa4type\xa5infer\xa2id\x01\xa1x"
    return head + b"\xdd" + n.to_bytes(4, "big") + b"\x01" * n


frames = [
    bomb(max_bytes - 64),                                     # element bomb under the byte limit
    b"\x81\xa1x\xc6" + (max_bytes).to_bytes(4, "big") + b"\0" * max_bytes,  # over the limit: error reply
    b"\x81\xa1x" + b"\x91" * 10_000 + b"\x01",                # nested too deeply
    os.urandom(4096),                                         # not msgpack
    b"\0" * (2 * max_bytes + 16),                             # over twice the limit: closed (1009)
]
if len(sys.argv) > 3:
    frames = [frames[int(i)] for i in sys.argv[3].split(",")]
threading.Thread(target=control, daemon=True).start()
sent = replies = 0
ws = None
while not done.is_set():
    on.wait()
    if done.is_set():
        break
    for frame in frames:
        try:
            if ws is None:
                ws = connect(url, compression=None, proxy=None, max_size=None)
                ws.recv(timeout=30)  # metadata
            ws.send(frame)
            sent += 1
            ws.recv(timeout=30)
            replies += 1
        except Exception:
            try:
                ws.close()
            except Exception:
                pass
            ws = None
print(sent, replies, flush=True)
"""


def _block(url: str, t0: int, requests: int) -> list[float]:
    """Latencies (ms) of `requests` "infer" calls from each of HONEST clients running at once."""
    out: list[list[float]] = [[] for _ in range(HONEST)]

    def run(k: int) -> None:
        with PolicyClient(url) as c:
            c.infer(observation(t0))  # warm
            for i in range(requests):
                start = time.perf_counter()
                c.infer(observation(t0 + i))
                out[k].append(1e3 * (time.perf_counter() - start))

    threads = [threading.Thread(target=run, args=(k,)) for k in range(HONEST)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert all(len(o) == requests for o in out), "an honest client did not finish"
    return [x for o in out for x in o]


def _p99_with_and_without_the_hostile_client(policy, blocks: int, requests: int) -> None:
    with PolicyServer(policy, ServerConfig(port=0, max_message_bytes=MAX_BYTES)) as srv:
        hostile = subprocess.Popen([sys.executable, "-c", HOSTILE_SCRIPT, srv.url, str(MAX_BYTES), *(
            [os.environ["HOSTILE_FRAMES"]] if "HOSTILE_FRAMES" in os.environ else [])],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                   preexec_fn=lambda: os.nice(19))
        try:
            p99 = {"unloaded": [], "loaded": []}
            errors_before = srv.errors
            for b in range(2 * blocks):
                kind = "loaded" if b % 2 else "unloaded"
                hostile.stdin.write("on\n" if kind == "loaded" else "off\n")
                hostile.stdin.flush()
                if kind == "loaded":
                    time.sleep(0.3)  # let the attack get going
                lat = _block(srv.url, 1000 * b, requests)
                p99[kind].append(float(np.percentile(lat, 99)))
            hostile.stdin.write("quit\n")
            hostile.stdin.flush()
            out, _ = hostile.communicate(timeout=60)
        finally:
            if hostile.poll() is None:
                hostile.kill()
                hostile.wait()
        sent, replies = (int(x) for x in out.split())
        with PolicyClient(srv.url) as c:  # still serving
            assert c.infer(observation(0)).shape == (1, 25, 66)
    unloaded, loaded = statistics.median(p99["unloaded"]), statistics.median(p99["loaded"])
    print(f"honest p99 per block (ms): unloaded {[round(x, 2) for x in p99['unloaded']]}, loaded "
          f"{[round(x, 2) for x in p99['loaded']]}; medians {unloaded:.2f} / {loaded:.2f} ms "
          f"({loaded / unloaded:.2f}x); hostile sent {sent} frames, {replies} answered, "
          f"server errors +{srv.errors - errors_before}")
    assert sent >= 2 * blocks, "the hostile client barely ran; the test measured nothing"
    assert srv.errors - errors_before >= blocks, "the hostile frames were not refused"
    assert loaded <= 2 * unloaded, (p99, sent)


@pytest.mark.skipif(not os.environ.get("OMEGA0_TIMING_TESTS"),
                    reason="a latency ratio: meaningful on an idle machine only (OMEGA0_TIMING_TESTS=1); beside "
                           "training jobs it measured 2.2x")
def test_a_hostile_client_does_not_double_the_honest_clients_p99_latency():
    _p99_with_and_without_the_hostile_client(ScriptedPolicy(norm_stats=make_real_norm_stats()), BLOCKS, REQUESTS)


class FixedSleepPolicy(ScriptedPolicy):
    """The stand-in policy, each call also sleeping CALL_S: an honest call's latency is then mostly a
    sleep, which a busy machine does not lengthen, and what is left to measure is the server's own
    delay of honest requests while it refuses the hostile frames."""

    CALL_S = 0.02

    def sample_actions(self, *args, **kwargs):
        time.sleep(self.CALL_S)
        return super().sample_actions(*args, **kwargs)


@pytest.mark.slow
def test_a_hostile_client_does_not_double_the_p99_latency_of_sleep_timed_calls():
    """The issue's bound (p99 with the hostile client within 2x of the p99 without), in CI: the same
    hostile process and honest clients, fewer blocks, the calls timed by a sleep."""
    _p99_with_and_without_the_hostile_client(FixedSleepPolicy(norm_stats=make_real_norm_stats()), 5, 25)


# ---------------------------------------------------------------------------------------------
# The same property in CI: turns, not a latency ratio

STEP_S = 0.012  # inference time per denoising step and observation (a sleep)
MAX_STEPS, MAX_BATCH, MAX_REQUEST_STEPS = 16, 4, 32
HOSTILE_REQUEST = (MAX_REQUEST_STEPS // MAX_BATCH, MAX_BATCH)  # (steps, batch) of a maximal hostile request: 8 x 4
OVER_CAPS = [(MAX_STEPS, MAX_BATCH), (MAX_STEPS + 1, 1)]  # steps x batch over the request cap; steps over its cap
HOSTILE_S = STEP_S * MAX_REQUEST_STEPS  # one capped hostile call: 0.384 s (a stall of the honest request's
# decoding longer than this could let a second hostile call in first: on a loaded machine they are milliseconds)
HONEST_S = STEP_S  # one honest call (1 step, batch 1)
PIPELINE = 32  # hostile requests kept in flight on its one connection
HONEST_REQUESTS = 5  # per honest client
MARGIN_S = 2.0  # scheduling noise is milliseconds (a first request, before the warm-up, once waited 1.6 s at load
# 8 on 2 cores); without turns
# an honest request would wait for the rest of the pipeline, (PIPELINE - 1) x HOSTILE_S ~ 12 s


class SleepPolicy:
    """A policy whose inference time is a sleep of STEP_S x steps x batch, so that how long a call holds
    the worker does not depend on the machine's load. Logs (task, t0, steps, batch, start, end)."""

    def __init__(self) -> None:
        self.norm_stats = make_real_norm_stats()
        self.log: list[tuple[str, float, int, int, float, float]] = []
        self.started = threading.Event()
        self.done = threading.Event()  # set: the measurement is over, calls return at once

    def sample_actions(self, observation, prefix=None, noise=None, steps=None):
        state = observation[STATE]
        batch, steps = int(state.shape[0]), int(steps or 10)
        start = time.perf_counter()
        self.started.set()
        self.done.wait(STEP_S * steps * batch)  # a sleep (that the end of the test cuts short)
        self.log.append((observation[TASK][0], float(state[0, 0]), steps, batch, start, time.perf_counter()))
        return torch.zeros(batch, 25, ACTION_DIM)


def _hostile_infer(i: int, steps: int, batch: int) -> bytes:
    return pack({"protocol": PROTOCOL_VERSION, "type": "infer", "id": i, "steps": steps, "observation": {
        STATE: np.full((batch, STATE_DIM), -1.0, np.float32), IMAGE_EGO: np.zeros((batch, 8, 8, 3), np.uint8),
        TASK: ["hostile"] * batch}})


def _pipelining_hostile(url: str, stop: threading.Event, replies: dict) -> None:
    """One connection that keeps PIPELINE requests in flight: maximal ones (steps x batch at the cap),
    and every fourth, from the first, asking for more than a cap allows (OVER_CAPS: steps x batch, or
    steps alone)."""
    from websockets.sync.client import connect

    with connect(url, compression=None, proxy=None, max_size=None) as ws:
        ws.recv(timeout=30)  # metadata
        ids = iter(range(1, 10**9))

        def send() -> None:
            i = next(ids)
            ws.send(_hostile_infer(i, *(OVER_CAPS[i // 4 % 2] if i % 4 == 1 else HOSTILE_REQUEST)))  # 1, 5: over caps

        for _ in range(PIPELINE):
            send()
        while not stop.is_set():
            reply = unpack(ws.recv(timeout=30))
            replies[reply["type"]] = replies.get(reply["type"], 0) + 1
            send()
        for _ in range(PIPELINE):  # read what is still in flight, or both sides' buffers fill and close stalls
            ws.recv(timeout=30)


@pytest.mark.slow
def test_a_pipelining_hostile_client_gets_one_turn_at_a_time():
    """Issue 31 #2 (fair scheduling), CI-safe: with a hostile client keeping 32 maximal requests in
    flight on one connection, two honest clients' requests each run after at most one hostile call
    (and one of the other honest client's), and wait at most one capped hostile call plus a margin;
    the hostile requests over the caps never reach the policy; the hostile client is served too."""
    policy = SleepPolicy()
    cfg = ServerConfig(port=0, max_steps=MAX_STEPS, max_batch=MAX_BATCH, max_request_steps=MAX_REQUEST_STEPS)
    stop = threading.Event()
    replies: dict[str, int] = {}
    sent: dict[float, float] = {}  # honest t0 -> when its request was sent
    with PolicyServer(policy, cfg) as srv:
        hostile = threading.Thread(target=_pipelining_hostile, args=(srv.url, stop, replies), daemon=True)
        hostile.start()
        assert policy.started.wait(30), "the hostile client's requests never reached the policy"

        def honest(k: int) -> None:
            with PolicyClient(srv.url) as c:
                c.infer(observation(-2), steps=1)  # warm (not measured): a first call's one-time costs
                for i in range(HONEST_REQUESTS):
                    obs = observation(100 * (k + 1) + i)
                    sent[float(100 * (k + 1) + i)] = time.perf_counter()
                    assert c.infer(obs, steps=1).shape == (1, 25, ACTION_DIM)

        threads = [threading.Thread(target=honest, args=(k,)) for k in range(2)]
        for th in threads:
            th.start()
        for th in threads:
            th.join(120)
        log = list(policy.log)
        policy.done.set()  # what the hostile client still has in flight runs at once
        stop.set()
        hostile.join(30)
    assert not any(th.is_alive() for th in threads), "an honest client did not finish"
    assert len(sent) == 2 * HONEST_REQUESTS
    honest_calls = [(t0, start) for task, t0, _, _, start, _ in log if task != "hostile" and t0 != -2]
    hostile_calls = [(start, end, steps * batch) for task, _, steps, batch, start, end in log if task == "hostile"]
    assert sorted(t0 for t0, _ in honest_calls) == sorted(sent), "every honest request ran exactly once"
    calls = dict(honest_calls)
    report = []
    contended = 0
    for t0, t_sent in sorted(sent.items()):
        start = calls[t0]
        before = sum(t_sent < h_start < start for h_start, _, _ in hostile_calls)  # hostile calls it waited for
        contended += any(h_start <= t_sent < h_end for h_start, h_end, _ in hostile_calls) or before > 0
        report.append((t0, round(start - t_sent, 3), before))
        assert before <= 1, ("an honest request waited for more than one hostile call", report)
        assert start - t_sent <= HOSTILE_S + 2 * HONEST_S + MARGIN_S, ("waited too long", report)
    print(f"honest (t0, wait s, hostile calls waited for): {report}; hostile calls {len(hostile_calls)}, "
          f"replies {replies}")
    # the test measured something: the hostile client was in the way of most honest requests (of nearly all,
    # unless the other honest client's request was running and the hostile client's next one not yet queued)
    assert contended >= HONEST_REQUESTS, report
    assert len(hostile_calls) >= HONEST_REQUESTS, "the hostile client was not served in turn"  # fairness, not priority
    assert max(cost for _, _, cost in hostile_calls) <= MAX_REQUEST_STEPS, "a request over the caps reached the policy"
    assert replies.get("error", 0) >= 2, "the hostile requests over the caps were not refused"
