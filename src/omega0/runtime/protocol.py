"""Wire format of the policy server: msgpack maps with numpy arrays as raw bytes.

An array travels as the map ``{"__ndarray__": True, "dtype": "<f4", "shape": [1, 25, 66],
"data": <bytes>}``. Decoding never unpickles anything: the dtype must be one of a short
list of plain numeric types (object, void, string and structured dtypes are refused), the
byte count must match the shape exactly, and the bytes are read with ``np.frombuffer``.
Every decoding problem raises `ProtocolError` with a message naming the field at fault;
the server turns it into an error reply.

Before msgpack builds a single object, `check_structure` walks the frame's headers and refuses
it when it holds more than `max_elements` objects, nests deeper than `MAX_NESTING` or carries
a string longer than `max_str_bytes`: a 15 MB frame of 15 million one-byte integers is within
the byte limit but would cost seconds and gigabytes to build; it is refused after reading
`max_elements` headers instead. Arrays travel as one binary blob each, so honest messages hold
a few dozen objects.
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
MAX_ELEMENTS = 10_000  # msgpack objects per message (an "infer" message holds ~30)
MAX_STR_BYTES = 64 * 1024  # longest string (a task instruction is at most a few KiB)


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


# The msgpack type byte of a scalar -> payload bytes after it.
_FIXED = {0xC0: 0, 0xC2: 0, 0xC3: 0, 0xCA: 4, 0xCB: 8, 0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8,
          0xD0: 1, 0xD1: 2, 0xD2: 4, 0xD3: 8}
# Type byte of a str/bin -> (width of its length field, what it is).
_SIZED = {0xC4: (1, "binary"), 0xC5: (2, "binary"), 0xC6: (4, "binary"),
          0xD9: (1, "string"), 0xDA: (2, "string"), 0xDB: (4, "string")}
# Type byte of an array/map -> (width of its count field, objects per entry).
_CONTAINERS = {0xDC: (2, 1), 0xDD: (4, 1), 0xDE: (2, 2), 0xDF: (4, 2)}


def check_structure(data: bytes | bytearray | memoryview, max_elements: int = MAX_ELEMENTS,
                    max_depth: int = MAX_NESTING, max_str_bytes: int = MAX_STR_BYTES) -> int:
    """Walk the msgpack headers of one frame without building any object; returns the number of
    objects. Raises `ProtocolError` as soon as a limit is passed (so the work is bounded by the
    limits, not by the frame), or when the frame is truncated, has trailing bytes or extension types."""
    view = memoryview(data)
    n = len(view)
    pos = elements = 0
    pending = [1]  # objects still to read at each open level; the root level holds one
    while pending:
        if pending[-1] == 0:
            pending.pop()
            continue
        pending[-1] -= 1
        if pos >= n:
            raise ProtocolError(f"not a valid msgpack message: truncated at byte {pos}")
        b = view[pos]
        pos += 1
        elements += 1
        if elements > max_elements:
            raise ProtocolError(f"message holds more than {max_elements} msgpack objects (send arrays as "
                                "raw-byte arrays, see omega0.runtime.protocol); refused before decoding")
        pos, count = _header(view, pos, b, max_str_bytes)
        if count:
            if count > max_elements:  # cannot fit; refuse before walking it
                raise ProtocolError(f"a container of {count} objects exceeds the limit of {max_elements} "
                                    "msgpack objects per message")
            if len(pending) > max_depth:
                raise ProtocolError(f"message nested deeper than {max_depth} levels")
            pending.append(count)
    if pos > n:
        raise ProtocolError(f"not a valid msgpack message: truncated ({n} bytes, {pos} declared)")
    if pos < n:
        raise ProtocolError(f"not a valid msgpack message: {n - pos} bytes after the end of the message")
    return elements


def _header(view: memoryview, pos: int, b: int, max_str_bytes: int) -> tuple[int, int]:
    """After type byte `b` (read at pos - 1): (where the next object starts, how many objects this one holds)."""
    if b <= 0x7F or b >= 0xE0:  # fixint
        return pos, 0
    if b <= 0x8F:  # fixmap
        return pos, 2 * (b & 0x0F)
    if b <= 0x9F:  # fixarray
        return pos, b & 0x0F
    if b <= 0xBF:  # fixstr
        return pos + (b & 0x1F), 0
    if b in _FIXED:
        return pos + _FIXED[b], 0
    if b in _SIZED or b in _CONTAINERS:
        width, per = _SIZED.get(b) or _CONTAINERS[b]
        if pos + width > len(view):
            raise ProtocolError(f"not a valid msgpack message: truncated at byte {pos}")
        size = int.from_bytes(view[pos:pos + width], "big")
        pos += width
        if b in _SIZED:
            if per == "string" and size > max_str_bytes:
                raise ProtocolError(f"a string of {size} bytes at byte {pos} exceeds the limit of "
                                    f"{max_str_bytes} bytes")
            return pos + size, 0
        return pos, size * per
    raise ProtocolError(f"not a valid msgpack message: type byte 0x{b:02x} at byte {pos - 1} "
                        "(extension types are not accepted)")


def pack(message: dict[str, Any]) -> bytes:
    """Encode a message (a map; numpy arrays and torch tensors become raw-byte arrays)."""
    return msgpack.packb(message, default=_encode_default, use_bin_type=True)


def unpack(data: bytes, max_bytes: int | None = None, max_elements: int = MAX_ELEMENTS,
           max_str_bytes: int = MAX_STR_BYTES) -> dict[str, Any]:
    """Decode one message; raises `ProtocolError` naming the problem. The structure is checked
    against the limits (`check_structure`) before anything is built."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise ProtocolError(f"expected a binary msgpack frame, got {type(data).__name__}")
    if max_bytes is not None and len(data) > max_bytes:
        raise ProtocolError(f"message of {len(data)} bytes exceeds the limit of {max_bytes} bytes")
    check_structure(data, max_elements=max_elements, max_str_bytes=max_str_bytes)
    limit = len(data)
    try:
        # Lengths are bounded by the message size, so a forged length cannot allocate more.
        obj = msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=min(limit, max_str_bytes),
            max_bin_len=limit,
            max_array_len=min(limit, max_elements),
            max_map_len=min(limit, max_elements),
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
