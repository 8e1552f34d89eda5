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
