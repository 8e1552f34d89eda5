"""Fuzzing the policy server's decode/validate path (issue 31, "Hardening II").

Arbitrary msgpack-able structures, arrays with forged headers, byte-level mutations of honest
messages and raw bytes go through `unpack` (the structure walk + msgpack + array decoding) and
through the server's own reply path (`PolicyServer._reply`, called directly: no socket, so each
example costs well under a millisecond). The guarantees checked:

- `unpack` returns a map or raises `ProtocolError`; nothing else escapes it;
- when it accepts, the structure walk counted exactly the objects msgpack built;
- every reply of the server is a map it can send (`pack` succeeds) whose type is a valid reply,
  and an error reply is a `ProtocolError` message, never an "internal error" (an exception the
  validation did not foresee).

Derandomized (`derandomize=True`), so CI runs the same examples every time; sized to take a few
seconds on a busy 2-core machine.
"""

from __future__ import annotations

import asyncio
import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omega0.data.keys import IMAGE_EGO, STATE
from omega0.runtime.protocol import (
    ALLOWED_DTYPES,
    ARRAY_MARKER,
    ProtocolError,
    check_structure,
    encode_array,
    pack,
    unpack,
)
from omega0.runtime.server import PolicyServer, ServerConfig, _Session

from .conftest import STATE_DIM, ScriptedPolicy, make_real_norm_stats, observation

FUZZ = settings(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.data_too_large])

KEYS = ["type", "id", "observation", "prefix", "noise", "steps", "task", "seed", "executor", "protocol",
        ARRAY_MARKER, "dtype", "shape", "data", STATE, IMAGE_EGO, "execute", "overlap"]
REPLY_TYPES = {"error", "pong", "metadata", "reset", "actions", "action"}

scalars = (st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
           | st.text(max_size=12) | st.binary(max_size=24))
# An array header, honest or forged: allowed and refused dtypes, odd shapes, wrong byte counts.
arrays = st.fixed_dictionaries({
    ARRAY_MARKER: st.just(True) | st.booleans() | st.integers(0, 1),
    "dtype": st.sampled_from(sorted(ALLOWED_DTYPES) + ["|O", "<U4", "|V8", ">f4", "f4", "<c8", ""]) | scalars,
    "shape": st.lists(st.integers(-2, 70), max_size=10) | scalars,
    "data": st.binary(max_size=64) | scalars,
})
trees = st.recursive(
    scalars | arrays,
    lambda children: st.lists(children, max_size=5)
    | st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=6), children, max_size=5),
    max_leaves=24,
)
# Messages of every type with fields drawn from the trees (and some plausible values).
typed = st.fixed_dictionaries(
    {"type": st.sampled_from(["infer", "act", "reset", "ping", "metadata", "bogus"]) | scalars},
    optional={"id": st.integers(-(2**63), 2**64 - 1) | scalars}
    | {k: trees | scalars for k in ("observation", "prefix", "noise", "steps", "task", "seed",
                                             "executor", "protocol")},
)
# Observations close to valid ones, so the checks past the first few are reached too.
obs_like = st.fixed_dictionaries(
    {"type": st.sampled_from(["infer", "act"]), "id": st.integers(0, 9),
     "observation": st.fixed_dictionaries({
         STATE: st.tuples(st.sampled_from(["<f4", "<f8", "<f2", "<i4"]),
                          st.sampled_from([[], [1], [2]]) | st.lists(st.integers(0, 9), max_size=3),
                          st.floats(width=32) | st.sampled_from([1e30, 3e38])),
         IMAGE_EGO: st.tuples(st.sampled_from(["|u1", "|u1", "<u2"]),
                              st.sampled_from([[8, 8, 3], [1, 8, 8, 3], [2, 4, 4, 3]])
                              | st.lists(st.integers(0, 9), min_size=2, max_size=5)),
         "task": st.text(max_size=6) | st.lists(st.text(max_size=4), max_size=3) | scalars})},
    optional={"steps": st.integers(-2, 300) | scalars, "prefix": trees, "noise": trees},
)


def _realize(msg: dict) -> dict:
    """obs_like's (dtype, shape[, fill]) tuples -> real encoded arrays."""
    obs = dict(msg["observation"])
    dtype, lead, fill = obs[STATE]
    shape = lead + [STATE_DIM]
    with np.errstate(over="ignore", invalid="ignore"):
        obs[STATE] = encode_array(np.full(shape, fill).astype(np.dtype(dtype)))
    dtype, shape = obs[IMAGE_EGO]
    obs[IMAGE_EGO] = encode_array(np.zeros(shape, np.dtype(dtype)))
    return {**msg, "observation": obs}


def _honest() -> list[bytes]:
    obs = observation(3)
    return [pack({"type": "infer", "id": 1, "observation": obs}),
            pack({"type": "infer", "id": 2, "observation": obs, "steps": 4,
                  "prefix": np.zeros((1, 5, 66), np.float32)}),
            pack({"type": "reset", "id": 3, "task": "t", "seed": 7, "executor": {"execute": 5}}),
            pack({"type": "act", "id": 4, "observation": obs}),
            pack({"type": "ping", "id": 5})]


@st.composite
def mutated(draw) -> bytes:
    """An honest message with a few bytes flipped, inserted, deleted, or cut off."""
    data = bytearray(draw(st.sampled_from(_honest())))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "delete", "truncate"]))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if op == "flip" and data:
            data[i] = draw(st.integers(0, 255))
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=5))
        elif op == "delete" and data:
            del data[i:i + draw(st.integers(1, 8))]
        elif op == "truncate":
            del data[i:]
    return bytes(data)


def _packed(strategy):
    return strategy.map(lambda m: msgpack.packb(m, use_bin_type=True))


frames = (st.binary(max_size=300) | _packed(trees) | _packed(typed) | _packed(obs_like.map(_realize))
          | mutated())


def _count(obj) -> int:
    """Objects msgpack builds for `obj` (a map entry is two: key and value)."""
    if isinstance(obj, dict):
        return 1 + sum(_count(k) + _count(v) for k, v in obj.items())
    if isinstance(obj, list):
        return 1 + sum(_count(v) for v in obj)
    return 1


@pytest.mark.slow
@settings(FUZZ, max_examples=1000)
@given(data=frames)
def test_unpack_returns_a_map_or_raises_protocol_error(data):
    try:
        msg = unpack(data, max_bytes=64 * 1024)
    except ProtocolError as exc:
        assert str(exc)  # the message names the problem
        return
    assert isinstance(msg, dict)
    raw = msgpack.unpackb(data, raw=False, strict_map_key=False)
    assert check_structure(data) == _count(raw)


@pytest.mark.slow
@settings(FUZZ, max_examples=300)
@given(tree=trees)
def test_msgpack_structures_without_array_markers_round_trip(tree):
    """Whatever plain structure a client sends in a map arrives unchanged (or is refused, never altered)."""
    message = {"x": tree}
    data = msgpack.packb(message, use_bin_type=True)
    try:
        out = unpack(data)
    except ProtocolError:
        return
    if ARRAY_MARKER not in repr(tree):
        assert repr(out) == repr(msgpack.unpackb(data, raw=False))  # repr: NaN == NaN


@pytest.fixture(scope="module")
def fuzz_server():
    """Not started: `_reply` needs only the decode and policy pools, which exist from construction."""
    srv = PolicyServer(ScriptedPolicy(norm_stats=make_real_norm_stats()),
                       ServerConfig(port=0, max_message_bytes=64 * 1024, max_batch=4))
    yield srv
    srv.stop()


def _reply(srv: PolicyServer, data: bytes, session: _Session) -> dict:
    return asyncio.run(srv._reply(data, session, time.perf_counter()))


@pytest.mark.slow
@settings(FUZZ, max_examples=600)
@given(data=frames)
def test_every_server_reply_is_a_clear_error_or_a_valid_answer(fuzz_server, data):
    session = _Session(id=1)
    for frame in (data, pack({"type": "reset", "id": 9, "task": "t"}), data):  # also with an "act" session
        reply = _reply(fuzz_server, frame, session)
        assert isinstance(reply, dict) and reply.get("type") in REPLY_TYPES, reply
        if reply["type"] == "error":
            assert isinstance(reply["error"], str) and reply["error"]
            assert not reply["error"].startswith("internal error"), reply["error"]
        id_ = reply.get("id")
        assert id_ is None or (isinstance(id_, int) and not isinstance(id_, bool))
        pack(reply)  # the server can always send its reply
    if session.executor is not None:
        session.executor.close()
