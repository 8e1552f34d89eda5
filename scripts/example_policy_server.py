"""A minimal policy server speaking omega0's policy protocol (version 2), without omega0.

It needs only numpy, msgpack and websockets, and implements what `omega0 eval rollout --policy
remote` uses (docs/protocol.md): the metadata message on connect, "infer", "ping", "metadata"
and error replies. Its policy is a constant, not learned: the data's mean motion latent and a
fixed hand command at every step — a template to put a real model behind (replace
`ConstantPolicy.chunk`).

    python scripts/example_policy_server.py --port 8766 [--norm-stats src/omega0/sim/assets/policy/norm_stats.json]
    omega0 eval rollout --policy remote --url ws://127.0.0.1:8766 --tasks pick_and_place --trials 2

Normalization. Without --norm-stats the server advertises identity statistics (latent mean 0,
std 1; hand and state min 0, max 1), so the normalized actions it returns are in the controller's
units as they are (latent in [-1, 1], hands in [0, 1]) and the state it receives is the raw
state. With --norm-stats FILE (omega0's norm_stats.json format) the actions it returns are
normalized with those statistics, as omega0's own policies' are.
"""

from __future__ import annotations

import argparse
import asyncio
import hashlib
import json
import logging

import msgpack
import numpy as np

PROTOCOL_VERSION = 2
STATE_DIM, LATENT_DIM, HAND_DIM = 49, 64, 2
ACTION_DIM = LATENT_DIM + HAND_DIM
STATE = "observation.state"
TASK = "task"
SCHEME = {"state": "minmax01", "action[:64]": "meanstd", "action[64:66]": "minmax01"}
ALLOWED_DTYPES = {"|b1", "|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8"}

log = logging.getLogger("example_policy_server")


# ----------------------------------------------------------------------------- wire format
def encode_array(arr: np.ndarray) -> dict:
    arr = np.ascontiguousarray(arr)
    if arr.dtype.itemsize > 1:
        arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
    return {"__ndarray__": True, "dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}


def _default(obj):
    if isinstance(obj, np.ndarray):
        return encode_array(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


def pack(message: dict) -> bytes:
    return msgpack.packb(message, default=_default, use_bin_type=True)


def _decode(obj):
    if isinstance(obj, dict):
        if obj.get("__ndarray__") is True:
            dtype, shape, data = obj.get("dtype"), obj.get("shape"), obj.get("data")
            if dtype not in ALLOWED_DTYPES or not isinstance(data, bytes) or not isinstance(shape, list):
                raise ValueError(f"bad array: dtype {dtype!r}, shape {shape!r}")
            arr = np.frombuffer(data, dtype=np.dtype(dtype))
            return arr.reshape(shape)  # raises if the byte count does not match the shape
        return {k: _decode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v) for v in obj]
    return obj


def unpack(data: bytes) -> dict:
    msg = msgpack.unpackb(data, raw=False, strict_map_key=True, max_ext_len=0)
    if not isinstance(msg, dict):
        raise ValueError("a message must be a map")
    return _decode(msg)


# ----------------------------------------------------------------------------- normalization
def identity_norm_stats() -> dict:
    """Stats under which normalized == raw: latent mean 0 / std 1, hands and state min 0 / max 1."""
    def moments(mean, std, lo, hi):
        return {"count": 1, "mean": [float(v) for v in mean], "std": [float(v) for v in std],
                "min": [float(v) for v in lo], "max": [float(v) for v in hi]}

    action = moments([0.0] * LATENT_DIM + [0.5] * HAND_DIM, [1.0] * LATENT_DIM + [0.5] * HAND_DIM,
                     [-1.0] * LATENT_DIM + [0.0] * HAND_DIM, [1.0] * ACTION_DIM)
    state = moments([0.5] * STATE_DIM, [0.5] * STATE_DIM, [0.0] * STATE_DIM, [1.0] * STATE_DIM)
    return canonical_norm_stats({"embodiment": "g1_dex3", "state": state, "action": action})


def canonical_norm_stats(d: dict) -> dict:
    """The canonical form the hash is computed over: these keys only, counts and dims as ints,
    every other number a float."""
    def moments(m: dict, dim: int) -> dict:
        out = {"count": int(m["count"])}
        for k in ("mean", "std", "min", "max"):
            values = [float(v) for v in m[k]]
            if len(values) != dim:
                raise ValueError(f"norm stats: {k} has {len(values)} values, expected {dim}")
            out[k] = values
        return out

    return {"version": 1, "embodiment": str(d.get("embodiment", "g1_dex3")), "state_dim": STATE_DIM,
            "action_dim": ACTION_DIM, "eps": float(d.get("eps", 1e-6)), "scheme": dict(SCHEME),
            "state": moments(d["state"], STATE_DIM), "action": moments(d["action"], ACTION_DIM)}


def norm_stats_hash(stats: dict) -> str:
    """sha256 of the canonical JSON: sorted keys, no whitespace."""
    return hashlib.sha256(json.dumps(stats, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def normalize_action(action: np.ndarray, stats: dict) -> np.ndarray:
    """(..., 66) raw -> normalized: latent (x - mean) / std, hands (x - min) / (max - min);
    a std or range below eps counts as 1."""
    a, eps = stats["action"], stats["eps"]
    mean, std = np.asarray(a["mean"]), np.asarray(a["std"])
    lo, hi = np.asarray(a["min"]), np.asarray(a["max"])
    off = np.concatenate([mean[:LATENT_DIM], lo[LATENT_DIM:]])
    scale = np.concatenate([std[:LATENT_DIM], (hi - lo)[LATENT_DIM:]])
    scale = np.where(scale < eps, 1.0, scale)
    return ((action - off) / scale).astype(np.float32)


def unnormalize_state(state: np.ndarray, stats: dict) -> np.ndarray:
    """(..., 49) normalized (min-max to [0, 1]) -> raw (for a model that wants the raw state)."""
    s, eps = stats["state"], stats["eps"]
    lo, hi = np.asarray(s["min"]), np.asarray(s["max"])
    scale = np.where(hi - lo < eps, 1.0, hi - lo)
    return state * scale + lo


# ----------------------------------------------------------------------------- the policy
class ConstantPolicy:
    """The same raw command at every step: the data's mean motion latent (0 in normalized units)
    and a fixed hand command. Replace `chunk` with a model: it gets the NORMALIZED state (and may
    read the images and the instruction) and returns NORMALIZED actions."""

    def __init__(self, stats: dict, horizon: int, fps: float, hand: float) -> None:
        self.stats, self.horizon, self.fps = stats, horizon, fps
        latent = np.asarray(stats["action"]["mean"][:LATENT_DIM], dtype=np.float64)  # raw units
        self.action = np.concatenate([latent, np.full(HAND_DIM, hand)])  # (66,) raw

    def chunk(self, observation: dict, state: np.ndarray, tasks: list[str]) -> np.ndarray:
        """(B, 49) normalized state -> (B, H, 66) NORMALIZED actions."""
        raw = np.broadcast_to(self.action, (state.shape[0], self.horizon, ACTION_DIM))
        return normalize_action(raw, self.stats)


# ----------------------------------------------------------------------------- the server
class Server:
    def __init__(self, policy: ConstantPolicy, stats: dict, views: list[str], max_batch: int = 8) -> None:
        self.policy, self.max_batch = policy, max_batch
        self.metadata = {
            "type": "metadata", "protocol": PROTOCOL_VERSION, "embodiment": stats["embodiment"],
            "action_dim": ACTION_DIM, "state_dim": STATE_DIM, "horizon": policy.horizon, "fps": float(policy.fps),
            "views": views, "image_size": None, "norm_stats": stats, "norm_stats_hash": norm_stats_hash(stats),
            "max_message_bytes": 16 * 2**20, "max_batch": max_batch,
        }

    async def handler(self, ws) -> None:
        await ws.send(pack(self.metadata))
        async for raw in ws:
            await ws.send(pack(self.reply(raw)))

    def reply(self, raw) -> dict:
        msg_id = None
        try:
            if not isinstance(raw, bytes):
                raise ValueError("send binary msgpack frames")
            msg = unpack(raw)
            msg_id = msg.get("id")
            if msg.get("protocol", PROTOCOL_VERSION) != PROTOCOL_VERSION:
                raise ValueError(f"the client speaks protocol {msg.get('protocol')!r}, this server {PROTOCOL_VERSION}")
            kind = msg.get("type")
            if kind == "ping":
                out = {"type": "pong"}
            elif kind == "metadata":
                out = dict(self.metadata)
            elif kind == "infer":
                out = {"type": "actions", "actions": self.infer(msg)}
            else:
                raise ValueError(f"unknown or unsupported message type {kind!r} (this server: infer, ping, metadata)")
        except Exception as exc:  # every problem is an error reply, never a dropped connection
            return {"type": "error", "id": msg_id, "error": f"{type(exc).__name__}: {exc}"}
        out["id"] = msg_id
        return out

    def infer(self, msg: dict) -> np.ndarray:
        obs = msg.get("observation")
        if not isinstance(obs, dict) or not isinstance(obs.get(STATE), np.ndarray):
            raise ValueError(f"observation[{STATE!r}] missing")
        state = obs[STATE].astype(np.float32)
        if state.shape[-1] != STATE_DIM or state.ndim not in (1, 2):
            raise ValueError(f"observation[{STATE!r}]: shape {state.shape}, expected (B, {STATE_DIM}) or "
                             f"({STATE_DIM},)")
        state = state.reshape(-1, STATE_DIM)
        if not 1 <= len(state) <= self.max_batch or not np.all(np.isfinite(state)):
            raise ValueError("observation state: batch out of range or non-finite values")
        task = obs.get(TASK, "")
        tasks = [task] * len(state) if isinstance(task, str) else list(task)
        # "prefix" (B, M, 66) and "noise" (B, H, 66), both normalized, may come too: a policy that
        # does not sample (this one) may ignore them; the client pins the prefix itself.
        return self.policy.chunk(obs, state, tasks)


async def serve(host: str, port: int, server: Server) -> None:
    from websockets.asyncio.server import serve as ws_serve

    async with ws_serve(server.handler, host, port, max_size=32 * 2**20, compression=None) as ws_server:
        bound = ws_server.sockets[0].getsockname()[1]
        print(f"example policy server on ws://{host}:{bound} (protocol {PROTOCOL_VERSION})", flush=True)
        await asyncio.get_running_loop().create_future()  # until interrupted


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8766, help="0 picks a free port (printed)")
    ap.add_argument("--norm-stats", default=None, metavar="FILE", help="omega0 norm_stats.json (default: identity)")
    ap.add_argument("--horizon", type=int, default=25, help="actions per chunk (default 25)")
    ap.add_argument("--hand", type=float, default=0.0, help="the hand command in [0, 1] (0 open, 1 closed)")
    ap.add_argument("--views", default="", help="comma-separated image keys to ask for (default none)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO)
    if args.norm_stats:
        with open(args.norm_stats) as f:
            stats = canonical_norm_stats(json.load(f))
    else:
        stats = identity_norm_stats()
    policy = ConstantPolicy(stats, args.horizon, 30.0, args.hand)
    views = [v for v in args.views.split(",") if v]
    try:
        asyncio.run(serve(args.host, args.port, Server(policy, stats, views)))
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
