"""Robot-side client of the policy server, and a policy adapter over it.

    with PolicyClient("ws://127.0.0.1:8765") as client:
        executor = RecedingHorizonExecutor(RemotePolicy(client), ExecutorConfig(), seed=0)
        executor.reset("put the apple in the drawer")
        action = executor.act(observation)         # one (66,) command per control step

The executor runs here, beside the robot's clock: it normalizes each observation's state and
denormalizes each command with the server's norm stats; the server only samples chunks.
"""

from __future__ import annotations

import itertools
import logging
import time
from typing import Any

import numpy as np

from omega0.data.keys import STATE, TASK
from omega0.runtime.protocol import PROTOCOL_VERSION, pack, unpack

logger = logging.getLogger(__name__)


REPLY_MAX_ELEMENTS = 1_000_000  # msgpack objects in one reply (the metadata's norm stats are lists)


class RemoteError(RuntimeError):
    """The server answered a request with an error reply."""


def _numpy(x) -> Any:
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    return x


class PolicyClient:
    """A blocking WebSocket client (one request at a time; use one client per thread)."""

    def __init__(self, url: str = "ws://127.0.0.1:8765", api_key: str | None = None, timeout: float = 30.0,
                 max_message_bytes: int = 64 * 2**20) -> None:
        from websockets.sync.client import connect  # lazy: the network stack only for the server and client

        headers = {"Authorization": f"Bearer {api_key}"} if api_key else None
        self.url, self.timeout = url, timeout
        self._ws = connect(url, additional_headers=headers, compression=None, proxy=None,
                           open_timeout=timeout, max_size=max_message_bytes, legacy=True)
        self._max_bytes = max_message_bytes
        self.metadata: dict[str, Any] = self._unpack(self._ws.recv(timeout=timeout))
        if self.metadata.get("type") != "metadata":
            raise RemoteError(f"{url}: expected a metadata message on connect, got {self.metadata.get('type')!r}")
        if self.metadata.get("protocol") != PROTOCOL_VERSION:
            raise RemoteError(f"{url}: server speaks protocol {self.metadata.get('protocol')}, this client "
                              f"{PROTOCOL_VERSION}; run the same omega0 version on both sides (the units of "
                              f"'infer' differ between versions)")
        self._ids = itertools.count(1)
        self.last_timing: dict[str, float] = {}

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        msg_id = next(self._ids)
        sent = time.perf_counter()
        self._ws.send(pack({"protocol": PROTOCOL_VERSION, **message, "id": msg_id}))
        reply = self._unpack(self._ws.recv(timeout=self.timeout))
        if reply.get("type") == "error":
            raise RemoteError(f"{self.url}: {reply.get('error')}")
        if reply.get("id") != msg_id:
            raise RemoteError(f"{self.url}: reply id {reply.get('id')!r} does not match request {msg_id}")
        timing = dict(reply.get("timing") or {})
        timing["roundtrip_ms"] = 1e3 * (time.perf_counter() - sent)
        self.last_timing = timing
        return reply

    def _unpack(self, data) -> dict[str, Any]:
        """A server's reply (metadata carries the norm stats: more objects than a request may hold)."""
        return unpack(data, max_elements=REPLY_MAX_ELEMENTS, max_str_bytes=self._max_bytes)

    def infer(self, observation: dict[str, Any], prefix=None, noise=None, steps: int | None = None) -> np.ndarray:
        """(B, H, 66) normalized actions for an observation with the NORMALIZED state (the policy's
        interface; see the server's docstring). `RecedingHorizonExecutor` over `RemotePolicy`
        normalizes it; `act` takes the raw observation instead."""
        msg: dict[str, Any] = {"type": "infer", "observation": self._observation(observation)}
        if prefix is not None and np.shape(prefix)[-2] > 0:
            msg["prefix"] = np.asarray(_numpy(prefix), dtype=np.float32)
        if noise is not None:
            msg["noise"] = np.asarray(_numpy(noise), dtype=np.float32)
        if steps is not None:
            msg["steps"] = int(steps)
        return self.request(msg)["actions"]

    def reset(self, task: str, seed: int = 0, **executor: Any) -> None:
        """Start an episode in a server-side executor owned by this connection."""
        self.request({"type": "reset", "task": task, "seed": seed, "executor": executor})

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        """One (66,) unnormalized command from this connection's server-side executor."""
        return self.request({"type": "act", "observation": self._observation(observation)})["action"]

    def ping(self) -> float:
        self.request({"type": "ping"})
        return self.last_timing["roundtrip_ms"]

    def norm_stats(self, norm_stats_type=None):
        """The served policy's NormStats, checked against the advertised hash."""
        if norm_stats_type is None:
            # lazy: keeps the client free of the dataset stack (pyarrow, PyAV)
            from omega0.data.normalize import NormStats as norm_stats_type
        stats = norm_stats_type.from_dict(self.metadata["norm_stats"])
        if stats.fingerprint() != self.metadata["norm_stats_hash"]:
            raise RemoteError(f"{self.url}: norm stats do not match their advertised hash")
        return stats

    def _observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        """Only what the policy reads travels: its views, the state and the task."""
        keys = set(self.metadata["views"]) | {STATE}
        out = {k: np.asarray(_numpy(v)) for k, v in observation.items() if k in keys}
        if TASK in observation:
            out[TASK] = observation[TASK]
        return out

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RemotePolicy:
    """`sample_actions` + `norm_stats` over a `PolicyClient`, for `RecedingHorizonExecutor` (which
    normalizes the state with these norm stats, the server's, before calling it).

    The executor reads only the views the server advertises (`image_keys`), so a lazy simulator
    renders only those. The sampling temperature is the server's optional metadata field
    "sample_noise_scale" when it advertises one (the executor's default, as a local checkpoint's).
    `send_noise=False` leaves the start noise to the server ("infer" without "noise"): the
    executor's own noise is then not sent, and the policy samples with its own temperature.
    """

    def __init__(self, client: PolicyClient, norm_stats_type=None, send_noise: bool = True) -> None:
        self.client = client
        self.norm_stats = client.norm_stats(norm_stats_type)
        self.metadata = client.metadata
        self.send_noise = bool(send_noise)
        scale = self.metadata.get("sample_noise_scale")
        if isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0.0 <= scale <= 1.0:
            self.sample_noise_scale = float(scale)

    def image_keys(self, task: str) -> tuple[str, ...]:
        """The views the served policy may read (the metadata's "views"; only these travel)."""
        return tuple(self.metadata.get("views") or ())

    def sample_actions(self, observation, prefix=None, noise=None, steps=None) -> np.ndarray:
        return self.client.infer(observation, prefix=prefix, noise=noise if self.send_noise else None, steps=steps)

    def reset(self) -> None:
        """Episode state lives in the robot-side executor; the server holds none for 'infer'."""
