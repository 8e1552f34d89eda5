"""Wire format of the policy server: msgpack maps with numpy arrays as raw bytes.

An array travels as the map ``{"__ndarray__": True, "dtype": "<f4", "shape": [1, 25, 66],
"data": <bytes>}``. Decoding never unpickles anything: the dtype must be one of a short
list of plain numeric types (object, void, string and structured dtypes are refused), the
byte count must match the shape exactly, and the bytes are read with ``np.frombuffer``.
Every decoding problem raises `ProtocolError` with a message naming the field at fault;
the server turns it into an error reply.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

# 2: "infer" carries the NORMALIZED state (the robot-side executor normalizes it with the
#    served norm stats); 1 carried the raw state. A client refuses a server of another version.
PROTOCOL_VERSION = 2
ARRAY_MARKER = "__ndarray__"

# Plain numeric dtypes only (little-endian on the wire); nothing that could carry objects.
ALLOWED_DTYPES: frozenset[str] = frozenset(
    {"|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"}
)
MAX_ARRAY_DIMS = 8
MAX_NESTING = 16


class ProtocolError(ValueError):
    """A message that cannot be decoded or does not have the expected content."""


def _encode_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "detach") and hasattr(obj, "cpu"):  # a torch tensor, without importing torch
        return encode_array(obj.detach().cpu().numpy())
    raise TypeError(f"cannot send an object of type {type(obj).__name__} over the policy protocol")


def encode_array(arr: np.ndarray) -> dict[str, Any]:
    arr = np.asarray(arr)
    if arr.dtype.hasobject or arr.dtype.kind not in "biuf":
        raise TypeError(f"refusing to send array of dtype {arr.dtype} (only plain numeric dtypes)")
    arr = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<") if arr.dtype.itemsize > 1 else arr.dtype)
    return {ARRAY_MARKER: True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}


def decode_array(obj: dict[str, Any], field: str = "array") -> np.ndarray:
    dtype = obj.get("dtype")
    shape = obj.get("shape")
    data = obj.get("data")
    if not isinstance(dtype, str) or dtype not in ALLOWED_DTYPES:
        raise ProtocolError(
            f"{field}: dtype {dtype!r} is not allowed (allowed: {', '.join(sorted(ALLOWED_DTYPES))})"
        )
    if not isinstance(shape, (list, tuple)) or len(shape) > MAX_ARRAY_DIMS or not all(
        isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape
    ):
        raise ProtocolError(f"{field}: shape must be a list of at most {MAX_ARRAY_DIMS} non-negative ints, got "
                            f"{shape!r}")
    if not isinstance(data, (bytes, bytearray)):
        raise ProtocolError(f"{field}: data must be raw bytes, got {type(data).__name__}")
    np_dtype = np.dtype(dtype)
    expected = math.prod(shape) * np_dtype.itemsize
    if len(data) != expected:
        raise ProtocolError(f"{field}: {len(data)} bytes do not match dtype {dtype} and shape {list(shape)} "
                            f"({expected} bytes)")
    return np.frombuffer(data, dtype=np_dtype).reshape(shape)


def _decode_tree(obj: Any, path: str, depth: int) -> Any:
    if depth > MAX_NESTING:
        raise ProtocolError(f"{path}: nested deeper than {MAX_NESTING} levels")
    if isinstance(obj, dict):
        if obj.get(ARRAY_MARKER) is True:
            return decode_array(obj, path)
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise ProtocolError(f"{path}: map keys must be strings, got {type(k).__name__}")
            out[k] = _decode_tree(v, f"{path}.{k}", depth + 1)
        return out
    if isinstance(obj, list):
        return [_decode_tree(v, f"{path}[{i}]", depth + 1) for i, v in enumerate(obj)]
    return obj


def pack(message: dict[str, Any]) -> bytes:
    """Encode a message (a map; numpy arrays and torch tensors become raw-byte arrays)."""
    return msgpack.packb(message, default=_encode_default, use_bin_type=True)


def unpack(data: bytes, max_bytes: int | None = None) -> dict[str, Any]:
    """Decode one message; raises `ProtocolError` naming the problem."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"expected a binary msgpack frame, got {type(data).__name__}")
    if max_bytes is not None and len(data) > max_bytes:
        raise ProtocolError(f"message of {len(data)} bytes exceeds the limit of {max_bytes} bytes")
    limit = len(data)
    try:
        # Lengths are bounded by the message size, so a forged length cannot allocate more.
        obj = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=limit,
            max_bin_len=limit,
            max_array_len=limit,
            max_map_len=limit,
            max_ext_len=0,
        )
    except Exception as exc:  # msgpack raises several types (ExtraData, FormatError, ValueError, ...)
        raise ProtocolError(f"not a valid msgpack message: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"a message must be a msgpack map, got {type(obj).__name__}")
    try:
        return _decode_tree(obj, "message", 0)
    except RecursionError:
        raise ProtocolError("message nested too deeply") from None
