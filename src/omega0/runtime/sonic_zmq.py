"""SONIC's ZMQ interface for an upper-level policy, as its released deployment speaks it.

SONIC's C++ deploy (GR00T-WholeBodyControl `gear_sonic_deploy`, `--input-type zmq_manager`)
SUBSCRIBES to one publisher, ours, and PUBLISHES the robot's state on its own socket:

    omega0 deploy sonic (GPU host)                      SONIC deploy (robot)
    PUB  bind tcp://HOST:5556   --- "pose"    v4 --->   SUB  connect --zmq-host HOST
                                --- "command"  --->     (start / stop / planner)
    SUB  connect ROBOT:5557     <-- "g1_debug" ----     PUB  bind *:5557 (msgpack, every tick)

A "packed" message is one ZMQ frame: the topic's bytes, a JSON header of exactly 1280
bytes padded with NUL, then the fields' bytes concatenated in the header's order:

    b"pose" + {"v":4,"endian":"le","count":1,"fields":[{"name":"token_state","dtype":"f32",
              "shape":[1,64]}, {"name":"frame_index","dtype":"i64","shape":[1]},
              {"name":"left_hand_joints","dtype":"f32","shape":[1,7]}, ...]} + payload
    b"command" + {"v":1,...,"fields":[start u8[1], stop u8[1], planner u8[1]]} + 3 bytes

`planner = 0` puts SONIC's manager in streamed-motion mode, where v4 tokens drive its
decoder. A `stop` makes SONIC leave its control loop and write its damping-only command.
Hand commands are Dex3 joint positions (7 per hand, Unitree's joint order). Nothing here
unpickles: the state is msgpack (plain maps, lists, numbers, strings).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

HEADER_SIZE = 1280  # ZMQPackedMessageSubscriber::HEADER_SIZE
POSE_TOPIC = "pose"
COMMAND_TOPIC = "command"
STATE_TOPIC = "g1_debug"
POSE_PORT = 5556  # SONIC's --zmq-port default: our PUB socket
STATE_PORT = 5557  # SONIC's ZMQOutputHandler binds here
TOKEN_VERSION = 4
TOKEN_BOUND = 1.25  # SONIC's reference client skips a chunk with any |token| above this
DEX3_JOINTS = 7

# dtype names of the header <-> little-endian numpy dtypes (the subscriber's GetElementSize table)
DTYPES = {"f32": "<f4", "f64": "<f8", "i32": "<i4", "i64": "<i8", "i16": "<i2", "f16": "<f2",
          "u8": "u1", "i8": "i1", "bool": "u1"}

# Dex3 joint positions of a closed hand (thumb_0..2, middle_0..1, index_0..1), as SONIC's
# G1GripperInverseKinematicsSolver closes it for its initial pose; open is all zeros.
# The right hand mirrors the left (every sign flipped).
DEX3_CLOSED_LEFT = np.array([0.0, 0.7, 0.7, -1.0, -1.5, -1.0, -1.5])
DEX3_CLOSED_RIGHT = -DEX3_CLOSED_LEFT


class SonicProtocolError(ValueError):
    """A message that does not follow SONIC's format (the message names the field)."""


def pack_message(topic: str, fields: list[tuple[str, np.ndarray]], version: int) -> bytes:
    """topic + 1280-byte JSON header + the fields' little-endian bytes, in order."""
    meta, payload = [], []
    reverse = {"<f4": "f32", "<f8": "f64", "<i4": "i32", "<i8": "i64", "|u1": "u8"}
    for name, value in fields:
        arr = np.ascontiguousarray(value)
        arr = arr.astype(arr.dtype.newbyteorder("<")) if arr.dtype.byteorder == ">" else arr
        code = reverse.get(arr.dtype.str)
        if code is None:
            raise SonicProtocolError(f"field {name!r}: dtype {arr.dtype} has no SONIC name")
        meta.append({"name": name, "dtype": code, "shape": list(arr.shape)})
        payload.append(arr.tobytes())
    header = json.dumps({"v": version, "endian": "le", "count": 1, "fields": meta}, separators=(",", ":"))
    raw = header.encode()
    if len(raw) > HEADER_SIZE:
        raise SonicProtocolError(f"header of {len(raw)} bytes exceeds SONIC's {HEADER_SIZE}")
    return topic.encode() + raw.ljust(HEADER_SIZE, b"\0") + b"".join(payload)


def pack_token(token: np.ndarray, frame_index: int, left_hand: np.ndarray | None = None,
               right_hand: np.ndarray | None = None) -> bytes:
    """A protocol-v4 `pose` message: token_state f32[1,D], frame_index i64[1], Dex3 hands f32[1,7]."""
    token = np.asarray(token, dtype=np.float32).reshape(1, -1)
    if not np.all(np.isfinite(token)):
        raise SonicProtocolError("token_state is not finite")
    fields = [("token_state", token), ("frame_index", np.array([int(frame_index)], dtype=np.int64))]
    for name, hand in (("left_hand_joints", left_hand), ("right_hand_joints", right_hand)):
        if hand is not None:
            hand = np.asarray(hand, dtype=np.float32)
            if hand.size != DEX3_JOINTS:
                raise SonicProtocolError(f"{name} needs {DEX3_JOINTS} Dex3 joint positions, got {hand.shape}")
            fields.append((name, hand.reshape(1, DEX3_JOINTS)))
    return pack_message(POSE_TOPIC, fields, TOKEN_VERSION)


def pack_command(start: bool, stop: bool, planner: bool = False) -> bytes:
    """A `command` message (start / stop control; planner=False: streamed tokens drive SONIC)."""
    fields = [(n, np.array([1 if v else 0], dtype=np.uint8)) for n, v in
              (("start", start), ("stop", stop), ("planner", planner))]
    return pack_message(COMMAND_TOPIC, fields, 1)


def unpack_message(data: bytes, topic: str) -> tuple[dict, dict[str, np.ndarray]]:
    """(header, {field: array}) of a packed message; SonicProtocolError naming what is wrong."""
    t = topic.encode()
    if not data.startswith(t):
        raise SonicProtocolError(f"message does not start with topic {topic!r}")
    body = data[len(t):]
    if len(body) < HEADER_SIZE:
        raise SonicProtocolError(f"{topic}: {len(body)} bytes after the topic, less than the {HEADER_SIZE}-byte header")
    try:
        header = json.loads(body[:HEADER_SIZE].split(b"\0", 1)[0])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SonicProtocolError(f"{topic}: header is not JSON ({exc})") from None
    if not isinstance(header, dict) or not isinstance(header.get("fields"), list):
        raise SonicProtocolError(f"{topic}: header has no 'fields' list")
    if header.get("endian", "le") not in ("le", "be"):
        raise SonicProtocolError(f"{topic}: header 'endian' must be 'le' or 'be', got {header.get('endian')!r}")
    order = ">" if header.get("endian") == "be" else "<"
    out, offset, payload = {}, 0, body[HEADER_SIZE:]
    for f in header["fields"]:
        name, code, shape = f.get("name"), f.get("dtype"), f.get("shape")
        if code not in DTYPES or not isinstance(shape, list):
            raise SonicProtocolError(f"{topic}: field {name!r} has dtype {code!r} / shape {shape!r}")
        dt = np.dtype(DTYPES[code]).newbyteorder(order)
        n = int(np.prod(shape)) * dt.itemsize
        if offset + n > len(payload):
            raise SonicProtocolError(f"{topic}: field {name!r} exceeds the payload")
        out[name] = np.frombuffer(payload[offset:offset + n], dtype=dt).reshape(shape)
        offset += n
    return header, out


# --------------------------------------------------------------------------- robot state (g1_debug)
@dataclass
class SonicRobotState:
    """One `g1_debug` message: joints in MuJoCo order, absolute angles (rad)."""

    index: int
    body_q: np.ndarray  # (29,)
    body_dq: np.ndarray  # (29,)
    base_quat: np.ndarray  # (4,) w, x, y, z (pelvis IMU)
    base_ang_vel: np.ndarray  # (3,)
    left_hand_q: np.ndarray  # (7,) Dex3
    right_hand_q: np.ndarray  # (7,)
    torso_quat: np.ndarray | None = None  # (4,) torso IMU when SONIC sends it


_STATE_FIELDS = (("body_q", 29), ("body_dq", 29), ("base_quat", 4), ("base_ang_vel", 3),
                 ("left_hand_q", DEX3_JOINTS), ("right_hand_q", DEX3_JOINTS))


def parse_state(data: bytes, topic: str = STATE_TOPIC) -> SonicRobotState:
    """A `g1_debug` message (topic + msgpack map) -> SonicRobotState, checked field by field."""
    import msgpack  # lazy: the wire format only for the server and client

    t = topic.encode()
    if not data.startswith(t):
        raise SonicProtocolError(f"state message does not start with topic {topic!r}")
    try:
        m = msgpack.unpackb(data[len(t):], raw=False, strict_map_key=True)
    except (ValueError, msgpack.UnpackException) as exc:
        raise SonicProtocolError(f"{topic}: payload is not msgpack ({exc})") from None
    if not isinstance(m, dict):
        raise SonicProtocolError(f"{topic}: payload is a {type(m).__name__}, not a map")
    vals = {}
    for key, n in _STATE_FIELDS:
        if key not in m:
            raise SonicProtocolError(f"{topic}: field {key!r} missing")
        try:
            v = np.asarray(m[key], dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise SonicProtocolError(f"{topic}: field {key!r} is not numeric") from None
        if v.shape != (n,) or not np.all(np.isfinite(v)):
            raise SonicProtocolError(f"{topic}: field {key!r} needs {n} finite numbers, got {v.shape}")
        vals[key] = v
    torso = m.get("body_torso_quat")
    torso = np.asarray(torso, dtype=np.float64).reshape(-1) if torso is not None else None
    if torso is not None and (torso.shape != (4,) or not np.all(np.isfinite(torso)) or not np.any(torso)):
        torso = None
    return SonicRobotState(index=int(m.get("index", -1)), torso_quat=torso, **vals)


def hand_to_dex3(hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The policy's two hand commands in [0, 1] (0 open, 1 closed) -> Dex3 joint positions."""
    c = np.clip(np.asarray(hand, dtype=np.float64).reshape(2), 0.0, 1.0)
    return c[0] * DEX3_CLOSED_LEFT, c[1] * DEX3_CLOSED_RIGHT


# --------------------------------------------------------------------------- sockets
def parse_endpoint(spec: str, default_port: int) -> tuple[str, int]:
    """'HOST[:PORT]' -> (host, port), a clear error otherwise."""
    spec = spec.strip()
    if spec.startswith("tcp://"):
        spec = spec[len("tcp://"):]
    host, sep, port = spec.rpartition(":")
    if not sep:
        host, port = spec, str(default_port)
    if not host:
        raise ValueError(f"endpoint {spec!r}: no host (give HOST[:PORT], e.g. 0.0.0.0:{default_port})")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"endpoint {spec!r}: port {port!r} is not a number") from None
    if not 0 <= p < 65536:  # 0: any free port (where we bind)
        raise ValueError(f"endpoint {spec!r}: port {p} out of range")
    return host, p


class SonicZmqLink:
    """Our side of SONIC's sockets: PUB (tokens, commands) bound at `bind`, SUB to the robot's state.

    `bind` is (host, port) of our publisher, which SONIC connects to (its --zmq-host/--zmq-port);
    `state` is (host, port) of SONIC's g1_debug publisher, or None for no state."""

    def __init__(self, bind: tuple[str, int], state: tuple[str, int] | None = None) -> None:
        import zmq  # lazy: ZMQ only for a real robot

        self._zmq = zmq
        self.context = zmq.Context()
        self.pub = self.context.socket(zmq.PUB)
        self.pub.setsockopt(zmq.LINGER, 500)  # a stop sent while closing still leaves
        self.pub.setsockopt(zmq.SNDHWM, 100)
        host, port = bind
        try:
            if port == 0:
                port = self.pub.bind_to_random_port(f"tcp://{host}")
            else:
                self.pub.bind(f"tcp://{host}:{port}")
        except zmq.ZMQError as exc:
            self.context.destroy(linger=0)
            raise OSError(f"cannot bind the SONIC publisher at tcp://{host}:{port}: {exc}") from None
        self.port = port
        self.sub = None
        if state is not None:
            self.sub = self.context.socket(zmq.SUB)
            self.sub.setsockopt(zmq.LINGER, 0)
            self.sub.setsockopt(zmq.CONFLATE, 1)  # only the newest state matters
            self.sub.setsockopt(zmq.SUBSCRIBE, STATE_TOPIC.encode())
            self.sub.connect(f"tcp://{state[0]}:{state[1]}")
        self.sent = 0

    def send(self, message: bytes) -> None:
        self.pub.send(message, copy=True)
        self.sent += 1

    def send_token(self, token, frame_index: int, left=None, right=None) -> None:
        self.send(pack_token(token, frame_index, left, right))

    def send_command(self, start: bool, stop: bool, planner: bool = False) -> None:
        self.send(pack_command(start, stop, planner))

    def read_state(self, timeout_s: float = 0.0) -> SonicRobotState | None:
        """The newest robot state, waiting up to `timeout_s`; None if none arrived."""
        if self.sub is None:
            return None
        if not self.sub.poll(int(timeout_s * 1000)):
            return None
        return parse_state(self.sub.recv())

    def close(self) -> None:
        self.context.destroy(linger=500)
