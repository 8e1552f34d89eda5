"""A fake SONIC deploy on loopback, written from SONIC's released C++ (not from omega0's code).

Sources (NVlabs/GR00T-WholeBodyControl, gear_sonic_deploy/src/g1/g1_deploy_onnx_ref/include/):
- input_interface/zmq_packed_message_subscriber.hpp: a SUB socket connects to the publisher and
  subscribes to the topic; PollOnce() memcmp's the topic prefix and strips it, needs at least
  HEADER_SIZE = 1280 bytes, takes the JSON as the bytes up to the first NUL (strnlen over 1280),
  reads "v", "endian", "count", "fields" [{name, dtype, shape}], sizes each field as
  prod(shape) * GetElementSize(dtype) (f64/i64 8, f32/i32 4, i16/f16 2, i8/u8/bool 1, else 4),
  and rejects a message whose fields exceed the payload;
- input_interface/zmq_endpoint_interface.hpp DecodeIntoMotionSequence, protocol v4:
  token_state required, f32 or f64, dimension = prod(shape); frame_index read as i64 when its
  dtype is "i64"; left/right_hand_joints of shape [7] or [N, 7], f32 or f64; byte swap when
  "endian" differs from the host's;
- input_interface/zmq_manager.hpp OnCommandReceived: fields start, stop, planner required, each
  bool/u8 (1 byte) or i32;
- output_interface/zmq_output_handler.hpp: state published as b"g1_debug" + a msgpack map with
  body_q, body_dq (29, MuJoCo order), base_quat, base_ang_vel, body_torso_quat, left/right_hand_q (7)...
"""

from __future__ import annotations

import json
import struct
import sys
import threading
import time

import msgpack
import numpy as np
import zmq

HEADER_SIZE = 1280


def element_size(dtype: str) -> int:
    if dtype in ("f64", "i64"):
        return 8
    if dtype in ("f32", "i32"):
        return 4
    if dtype in ("i16", "f16"):
        return 2
    if dtype in ("i8", "u8", "bool"):
        return 1
    return 4


def poll_once(packed: bytes, topic: str):
    """PollOnce(): (header, [field bytes]) or None where SONIC drops the message."""
    t = topic.encode()
    if len(packed) < len(t) or packed[:len(t)] != t:
        return None
    data = packed[len(t):]
    if len(data) < HEADER_SIZE:
        return None
    raw = data[:HEADER_SIZE]
    json_len = raw.find(b"\0")
    json_len = HEADER_SIZE if json_len < 0 else json_len
    try:
        j = json.loads(raw[:json_len].decode())
    except ValueError:
        return None
    header = {"v": j.get("v", 0), "endian": j.get("endian", ""), "count": j.get("count", -1), "fields": []}
    for f in j.get("fields", []) if isinstance(j.get("fields"), list) else []:
        header["fields"].append({"name": f.get("name", ""), "dtype": f.get("dtype", ""),
                                 "shape": [int(d) for d in f.get("shape", [])]})
    body, offset, bufs = data[HEADER_SIZE:], 0, []
    for f in header["fields"]:
        n = int(np.prod(f["shape"])) * element_size(f["dtype"]) if f["shape"] else 0
        if offset + n > len(body):
            return None
        bufs.append(body[offset:offset + n])
        offset += n
    return header, bufs


def _swap(header) -> bool:
    data_le = header["endian"] in ("le", "")
    return (sys.byteorder == "little") != data_le


def _floats(buf: bytes, dtype: str, n: int, swap: bool):
    fmt = {"f32": "f", "f64": "d"}[dtype]
    order = (">" if sys.byteorder == "little" else "<") if swap else "="
    return list(struct.unpack(f"{order}{n}{fmt}", buf[: n * struct.calcsize(fmt)]))


def decode_v4(header, bufs):
    """DecodeIntoMotionSequence for v4: {'token', 'frame_index', 'left', 'right'} or an error string."""
    if header["v"] != 4:
        return f"protocol version {header['v']}"
    idx = {f["name"]: i for i, f in enumerate(header["fields"])}
    if "token_state" not in idx:
        return "Version 4 missing required field 'token_state'"
    swap = _swap(header)
    tf = header["fields"][idx["token_state"]]
    dim = int(np.prod(tf["shape"]))
    if tf["dtype"] not in ("f32", "f64"):
        return f"Version 4: unsupported dtype '{tf['dtype']}' for token_state"
    out = {"token": np.array(_floats(bufs[idx["token_state"]], tf["dtype"], dim, swap)), "frame_index": None,
           "left": None, "right": None, "token_shape": tf["shape"], "token_dtype": tf["dtype"]}
    fi = idx.get("frame_index")
    if fi is not None and header["fields"][fi]["dtype"] == "i64" and len(bufs[fi]) >= 8:
        order = (">" if sys.byteorder == "little" else "<") if swap else "="
        out["frame_index"] = struct.unpack(f"{order}q", bufs[fi][:8])[0]
    for side in ("left", "right"):
        k = idx.get(f"{side}_hand_joints")
        if k is None:
            continue
        f = header["fields"][k]
        shape_ok = (len(f["shape"]) == 1 and f["shape"][0] == 7) or (len(f["shape"]) == 2 and f["shape"][1] == 7)
        if shape_ok and f["dtype"] in ("f32", "f64"):
            out[side] = np.array(_floats(bufs[k], f["dtype"], 7, swap))
        elif not shape_ok:
            return f"Protocol v4: Invalid {side}_hand_joints shape"
    return out


def decode_command(header, bufs):
    """OnCommandReceived: {'start','stop','planner'} or None (missing fields)."""
    idx = {f["name"]: i for i, f in enumerate(header["fields"])}
    if not all(k in idx for k in ("start", "stop", "planner")):
        return None
    out = {}
    for k in ("start", "stop", "planner"):
        f, b = header["fields"][idx[k]], bufs[idx[k]]
        if f["dtype"] in ("bool", "u8") and len(b) >= 1:
            out[k] = b[0] != 0
        elif f["dtype"] == "i32" and len(b) >= 4:
            out[k] = struct.unpack("<i" if not _swap(header) else ">i", b[:4])[0] != 0
        else:
            out[k] = False
    return out


class FakeSonic:
    """SUBs to omega0's publisher ('pose' and 'command', one socket each as SONIC does) and
    publishes 'g1_debug' at 50 Hz. Everything received is recorded with its receive time."""

    def __init__(self, publish_state: bool = True):
        self.ctx = zmq.Context()
        self.subs = {}
        self.state_pub = self.ctx.socket(zmq.PUB)
        self.state_pub.setsockopt(zmq.LINGER, 0)
        self.state_port = self.state_pub.bind_to_random_port("tcp://127.0.0.1")
        self.tokens: list[dict] = []  # decoded v4 messages + "t"
        self.commands: list[dict] = []  # decoded commands + "t", + "after_tokens": tokens seen before it
        self.dropped: list[str] = []  # what SONIC would have rejected, and why
        self.publish_state = publish_state
        self.state_index = 0
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._publish, daemon=True)]
        self._threads[0].start()

    def connect(self, pose_port: int) -> None:
        """SONIC's --zmq-host/--zmq-port: connect a SUB per topic to omega0's publisher."""
        for topic in ("pose", "command"):
            s = self.ctx.socket(zmq.SUB)
            s.setsockopt(zmq.RCVTIMEO, 50)
            s.setsockopt(zmq.LINGER, 0)
            s.connect(f"tcp://127.0.0.1:{pose_port}")
            s.setsockopt(zmq.SUBSCRIBE, topic.encode())
            self.subs[topic] = s
            th = threading.Thread(target=self._recv, args=(topic,), daemon=True)
            th.start()
            self._threads.append(th)

    def _recv(self, topic):
        sock = self.subs[topic]
        while not self._stop.is_set():
            try:
                msg = sock.recv()
            except zmq.Again:
                continue
            except zmq.ZMQError:
                return
            t = time.monotonic()
            parsed = poll_once(msg, topic)
            if parsed is None:
                self.dropped.append(f"{topic}: PollOnce rejected")
                continue
            if topic == "pose":
                d = decode_v4(*parsed)
                if isinstance(d, str):
                    self.dropped.append(d)
                    continue
                d["t"] = t
                self.tokens.append(d)
            else:
                c = decode_command(*parsed)
                if c is None:
                    self.dropped.append("Command missing fields (need: start, stop, planner)")
                    continue
                c["t"], c["after_tokens"] = t, len(self.tokens)
                self.commands.append(c)

    def state_message(self):
        q = np.array([-0.312, 0.0, 0.0, 0.669, -0.363, 0.0] * 2 + [0.0] * 3
                     + [0.2, 0.2, 0.0, 0.6, 0.0, 0.0, 0.0, 0.2, -0.2, 0.0, 0.6, 0.0, 0.0, 0.0])
        m = {"control_loop_type": "cpp", "index": self.state_index, "ros_timestamp": 0.0,
             "base_quat": [1.0, 0.0, 0.0, 0.0], "base_ang_vel": [0.0, 0.0, 0.0],
             "body_torso_quat": [1.0, 0.0, 0.0, 0.0], "body_torso_ang_vel": [0.0, 0.0, 0.0],
             "body_q": q.tolist(), "body_dq": [0.0] * 29, "left_hand_q": [0.0] * 7, "left_hand_dq": [0.0] * 7,
             "right_hand_q": [0.0] * 7, "right_hand_dq": [0.0] * 7, "last_action": q.tolist(),
             "last_left_hand_action": [0.0] * 7, "last_right_hand_action": [0.0] * 7, "token_state": []}
        return b"g1_debug" + msgpack.packb(m)

    def _publish(self):
        while not self._stop.is_set():
            if self.publish_state:
                self.state_pub.send(self.state_message())
                self.state_index += 1
            time.sleep(0.02)

    def wait_for(self, cond, timeout=10.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.01)
        return False

    def close(self):
        self._stop.set()
        for th in self._threads:
            th.join(2)
        self.ctx.destroy(linger=0)
