import msgpack
import numpy as np
import pytest
import torch

from omega0.runtime.protocol import ProtocolError, pack, unpack


@pytest.mark.parametrize("dtype", ["bool", "uint8", "uint16", "int32", "int64", "float16", "float32", "float64"])
def test_array_roundtrip(dtype):
    arr = (np.arange(24).reshape(2, 3, 4) % 2).astype(dtype)
    out = unpack(pack({"x": arr, "nested": {"list": [arr[0], 3, "s"]}}))
    assert out["x"].dtype == arr.dtype and out["x"].shape == arr.shape
    np.testing.assert_array_equal(out["x"], arr)
    np.testing.assert_array_equal(out["nested"]["list"][0], arr[0])


def test_torch_tensor_and_noncontiguous_are_sent_as_arrays():
    t = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    np.testing.assert_array_equal(unpack(pack({"t": t}))["t"], t.numpy())
    a = np.arange(12).reshape(3, 4).T
    np.testing.assert_array_equal(unpack(pack({"a": a}))["a"], a)


def test_object_and_string_dtypes_refused_on_send():
    with pytest.raises(TypeError, match="dtype"):
        pack({"x": np.array([object()], dtype=object)})
    with pytest.raises(TypeError, match="dtype"):
        pack({"x": np.array(["a"])})


def _raw(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize(
    "field, message",
    [
        ({"__ndarray__": True, "dtype": "|O", "shape": [1], "data": b"\0" * 8}, "dtype '|O' is not allowed"),
        ({"__ndarray__": True, "dtype": "<U1", "shape": [1], "data": b"\0" * 4}, "not allowed"),
        ({"__ndarray__": True, "dtype": "<f4", "shape": [2], "data": b"\0" * 4}, "4 bytes do not match"),
        ({"__ndarray__": True, "dtype": "<f4", "shape": [-1], "data": b""}, "shape"),
        ({"__ndarray__": True, "dtype": "<f4", "shape": [1], "data": "text"}, "raw bytes"),
    ],
)
def test_bad_arrays_name_the_field(field, message):
    with pytest.raises(ProtocolError, match=message) as err:
        unpack(_raw({"observation": {"observation.state": field}}))
    assert "message.observation.observation.state" in str(err.value)


def test_bad_messages():
    with pytest.raises(ProtocolError, match="msgpack map"):
        unpack(_raw([1, 2, 3]))
    with pytest.raises(ProtocolError, match="not a valid msgpack"):
        unpack(b"\xc1\xff\x00")
    with pytest.raises(ProtocolError, match="exceeds the limit"):
        unpack(_raw({"a": b"x" * 100}), max_bytes=50)
    with pytest.raises(ProtocolError, match="binary"):
        unpack("a text frame")
    with pytest.raises(ProtocolError, match="not a valid msgpack"):
        unpack(msgpack.packb({"a": msgpack.ExtType(1, b"xx")}))
    with pytest.raises(ProtocolError, match="nested"):
        deep = {}
        for _ in range(40):
            deep = {"a": deep}
        unpack(_raw(deep))


def _element_bomb(n: int) -> bytes:
    """{"type": "infer", "id": 1, "x": [1] * n} as msgpack, built without building the list."""
    head = b"\x83" + _raw("type") + _raw("infer") + _raw("id") + _raw(1) + _raw("x")
    return head + b"\xdd" + n.to_bytes(4, "big") + b"\x01" * n


def test_an_element_bomb_is_refused_before_anything_is_built():
    """15 MB of one-byte elements is under the byte limit; the header walk stops after
    MAX_ELEMENTS objects (issue 31 #1) instead of building 15 million objects."""
    from omega0.runtime.protocol import MAX_ELEMENTS

    with pytest.raises(ProtocolError, match=f"container of 15000000 objects exceeds the limit of {MAX_ELEMENTS}"):
        unpack(_element_bomb(15_000_000), max_bytes=16 * 2**20)
    # many small containers, each under the limit, add up: refused on the running count
    flat = b"\xdc" + (5000).to_bytes(2, "big") + b"\x92\x01\x01" * 5000
    with pytest.raises(ProtocolError, match="more than 10000 msgpack objects"):
        unpack(_raw({"x": msgpack.unpackb(flat)}))
    with pytest.raises(ProtocolError, match="more than 100 msgpack objects"):
        unpack(_raw({"x": [[1] * 10] * 20}), max_elements=100)


@pytest.mark.parametrize("payload, problem", [
    (b"\x81\xa1x" + b"\x91" * 20 + b"\x01", "nested deeper than 16"),
    (_raw({"task": "x" * (70 * 1024)}), "string of 71680 bytes"),
    (_raw({"x": 1})[:-1], "truncated"),
    (_raw({"x": 1}) + b"\x01", "bytes after the end"),
    (b"\x81\xa1x\xd4\x01\x00", "extension types"),
    (b"\x81\xa1x\xc1", "type byte 0xc1"),
    (b"\x81\xa1x\xc6\xff\xff\xff\xff", "truncated"),  # a forged bin length
])
def test_structure_limits_name_the_problem(payload, problem):
    with pytest.raises(ProtocolError, match=problem):
        unpack(payload)


def test_the_structure_walk_counts_what_msgpack_builds():
    from omega0.runtime.protocol import check_structure

    msg = {"type": "infer", "id": 3, "observation": {"a": np.zeros((2, 3), np.float32), "t": ["u", "v"]},
           "f": 1.5, "n": None, "b": True, "neg": -3, "big": 2**40, "s": "é" * 40, "bin": b"\0" * 300}
    data = pack(msg)
    assert check_structure(data) > 20
    out = unpack(data)
    assert out["observation"]["t"] == ["u", "v"] and out["big"] == 2**40 and out["s"] == "é" * 40
