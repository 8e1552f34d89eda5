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

from omega0.runtime.client import PolicyClient
from omega0.runtime.server import PolicyServer, ServerConfig

from .conftest import ScriptedPolicy, make_real_norm_stats, observation

MAX_BYTES = 2 * 2**20
BLOCKS = 6  # of each kind, alternating
REQUESTS = 100  # per honest client and block
HONEST = 2

HOSTILE = r"""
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


def _block(url: str, t0: int) -> list[float]:
    """Latencies (ms) of REQUESTS "infer" calls from each of HONEST clients running at once."""
    out: list[list[float]] = [[] for _ in range(HONEST)]

    def run(k: int) -> None:
        with PolicyClient(url) as c:
            c.infer(observation(t0))  # warm
            for i in range(REQUESTS):
                start = time.perf_counter()
                c.infer(observation(t0 + i))
                out[k].append(1e3 * (time.perf_counter() - start))

    threads = [threading.Thread(target=run, args=(k,)) for k in range(HONEST)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(60)
    assert all(len(o) == REQUESTS for o in out), "an honest client did not finish"
    return [x for o in out for x in o]


@pytest.mark.skipif(not os.environ.get("OMEGA0_TIMING_TESTS"),
                    reason="a latency ratio: meaningful on an idle machine only (OMEGA0_TIMING_TESTS=1); beside "
                           "training jobs it measured 2.2x")
def test_a_hostile_client_does_not_double_the_honest_clients_p99_latency():
    policy = ScriptedPolicy(norm_stats=make_real_norm_stats())
    with PolicyServer(policy, ServerConfig(port=0, max_message_bytes=MAX_BYTES)) as srv:
        hostile = subprocess.Popen([sys.executable, "-c", HOSTILE, srv.url, str(MAX_BYTES), *(
            [os.environ["HOSTILE_FRAMES"]] if "HOSTILE_FRAMES" in os.environ else [])],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                   preexec_fn=lambda: os.nice(19))
        try:
            p99 = {"unloaded": [], "loaded": []}
            errors_before = srv.errors
            for b in range(2 * BLOCKS):
                kind = "loaded" if b % 2 else "unloaded"
                hostile.stdin.write("on\n" if kind == "loaded" else "off\n")
                hostile.stdin.flush()
                if kind == "loaded":
                    time.sleep(0.3)  # let the attack get going
                lat = _block(srv.url, 1000 * b)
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
    assert sent >= 2 * BLOCKS, "the hostile client barely ran; the test measured nothing"
    assert srv.errors - errors_before >= BLOCKS, "the hostile frames were not refused"
    assert loaded <= 2 * unloaded, (p99, sent)
