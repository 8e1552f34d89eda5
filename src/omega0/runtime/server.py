"""Policy server: a policy behind a WebSocket, for robots and for several clients at once.

Protocol (msgpack maps, arrays as raw bytes, see `omega0.runtime.protocol`):

    server -> client on connect   {"type": "metadata", "embodiment", "action_dim", "state_dim",
                                   "horizon", "fps", "views", "image_size", "norm_stats_hash",
                                   "norm_stats", "max_message_bytes", "max_batch", "protocol"}
    {"type": "infer", "id", "observation", "prefix"?, "noise"?, "steps"?}
                               -> {"type": "actions", "id", "actions": (B, H, 66) normalized, "timing"}
    {"type": "reset", "id", "task", "seed"?, "executor"?: {ExecutorConfig fields}}
                               -> {"type": "reset", "id", "timing"}
    {"type": "act", "id", "observation"} -> {"type": "action", "id", "action": (66,), "step", "timing"}
    {"type": "ping", "id"}     -> {"type": "pong", "id"}
    anything wrong             -> {"type": "error", "id", "error": "<what and where>"}

Units. "infer" is the policy's own interface: its observation's state is NORMALIZED (with the
advertised "norm_stats"), like its prefix, noise and reply; `RemotePolicy` under the robot-side
executor sends it so. "act" takes the robot's observation as it is (raw state) and replies with an
unnormalized command: the session's executor normalizes and denormalizes, once each. Protocol 2
(`PROTOCOL_VERSION`); protocol 1 sent the raw state in "infer", and a client refuses a server whose
"protocol" differs from its own.

Episode state. "infer" is stateless: the robot-side `RecedingHorizonExecutor` over a
`RemotePolicy` keeps the episode (prefix, blending, safety live beside the robot's clock;
this is the deployment path). "reset"/"act" give each connection its own server-side
executor instead, for clients that cannot run one. Either way clients never share state.

Inference runs on one worker thread (the policy is not assumed thread-safe); the event
loop keeps serving other clients, health checks and error replies meanwhile. Messages are
decoded off the event loop too, after a header walk that refuses a frame of more than
`max_elements` msgpack objects, deeper than 16 levels or with a string over `max_str_bytes`
(`omega0.runtime.protocol.check_structure`): a frame of millions of tiny elements is refused
in milliseconds instead of being built. Scheduling: a connection has at most one request in
the worker's FIFO queue (its next message is read once it is answered), so requests of
different connections alternate; and the cost of one request is capped (`max_steps`
denoising steps, `max_batch` observations, `max_request_steps` steps x batch), so another
client waits at most about one capped request. The caps are `omega0 serve policy` flags. `timing` in
every reply: decode_ms (parse + validate), queue_ms (waiting for the worker), infer_ms,
server_ms (receipt to reply). GET /healthz answers "ok". With an API key, connections must
send `Authorization: Bearer <key>` (or `X-API-Key: <key>`); /healthz stays open.
Messages above `max_message_bytes` get an error reply; above twice that the WebSocket
layer closes the connection with code 1009 (message too big) before reading it. A connection
that sends nothing for `idle_timeout_s` is closed (code 1001), so idle clients cannot hold
every one of the `max_clients` slots. Serving beyond loopback without an API key logs a warning.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import hmac
import http
import ipaddress
import itertools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from omega0.data.keys import FPS, IMAGE_EGO, VIEW_KEYS
from omega0.embodiment import ACTION_DIM, get_embodiment
from omega0.runtime.executor import ExecutorConfig, RecedingHorizonExecutor
from omega0.runtime.observation import check_observation, optional_array
from omega0.runtime.protocol import MAX_ELEMENTS, MAX_STR_BYTES, PROTOCOL_VERSION, ProtocolError, pack, unpack
from omega0.runtime.safety import SafetyStop

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServerConfig:
    host: str = "127.0.0.1"
    port: int = 8765  # 0 picks a free port
    api_key: str | None = None
    max_message_bytes: int = 16 * 2**20
    max_batch: int = 8
    max_clients: int = 64
    max_steps: int = 100  # largest denoising `steps` a client may ask for (the presets sample 10)
    max_request_steps: int = 256  # largest steps x batch of one "infer" (bounds how long it holds the worker)
    max_elements: int = MAX_ELEMENTS  # msgpack objects per message (refused before decoding)
    max_task_chars: int = 4096  # longest task instruction (the text encoder's cache keys on it)
    idle_timeout_s: float | None = 300.0  # close a connection silent this long (None: never)
    executor: ExecutorConfig = dataclasses.field(default_factory=ExecutorConfig)  # for "act" sessions

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ValueError(f"ServerConfig.port must be in [0, 65535], got {self.port}")
        if self.max_message_bytes < 1024:
            raise ValueError(f"ServerConfig.max_message_bytes must be >= 1024, got {self.max_message_bytes}")
        for name in ("max_batch", "max_clients", "max_task_chars", "max_steps", "max_request_steps", "max_elements"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ServerConfig.{name} must be an integer >= 1, got {v!r}")
        if self.idle_timeout_s is not None and not self.idle_timeout_s > 0:
            raise ValueError(f"ServerConfig.idle_timeout_s must be positive or None, got {self.idle_timeout_s}")
        if self.api_key is not None and not self.api_key:
            raise ValueError("ServerConfig.api_key must be a non-empty string or None")


def policy_metadata(policy) -> dict[str, Any]:
    """What a client needs to know about `policy` (read from its config and norm stats)."""
    cfg = getattr(policy, "config", None)
    ns = policy.norm_stats
    emb = getattr(ns, "embodiment", None) or getattr(cfg, "embodiment", None)
    emb = get_embodiment(emb if isinstance(emb, str) else emb.name)
    views = _policy_views(cfg)
    image_size = getattr(cfg, "image_size", None)
    return {
        "type": "metadata",
        "protocol": PROTOCOL_VERSION,
        "embodiment": emb.name,
        "action_dim": ACTION_DIM,
        "state_dim": emb.state_dim,
        "horizon": int(getattr(cfg, "horizon", 25)),
        "fps": float(getattr(cfg, "fps", FPS)),
        "views": [str(v) for v in views],
        "image_size": None if image_size is None else [int(s) for s in image_size],
        "norm_stats_hash": ns.fingerprint(),
        "norm_stats": ns.to_dict(),
    }


def _policy_views(cfg) -> tuple[str, ...]:
    """Every view the policy may read: an Omega0Config's view mode ("ego", or "omni" with
    per-task views), a plain `views` attribute, else the ego camera."""
    if cfg is None:
        return (IMAGE_EGO,)
    if getattr(cfg, "views", None):
        return tuple(cfg.views)
    if getattr(cfg, "view_mode", "ego") == "ego":
        return (IMAGE_EGO,)
    keys = [cfg.default_view] + [v for _, v in getattr(cfg, "task_views", ())]
    return tuple(k for k in VIEW_KEYS if k in keys)


class _SessionPolicy:
    """A shared policy as seen by one connection's executor: reset() does not touch others."""

    def __init__(self, policy) -> None:
        self._policy = policy
        self.norm_stats = policy.norm_stats

    def sample_actions(self, observation, prefix=None, noise=None, steps=None):
        return self._policy.sample_actions(observation, prefix=prefix, noise=noise, steps=steps)

    def reset(self) -> None:  # per-episode state of a server session lives in its executor
        pass


@dataclass
class _Session:
    id: int
    executor: RecedingHorizonExecutor | None = None
    requests: int = 0
    stopped: str | None = None  # why the safety guard ended this connection's episode


class PolicyServer:
    """Serve `policy` (anything with sample_actions + norm_stats) over WebSocket."""

    def __init__(self, policy, config: ServerConfig | None = None, metadata: dict[str, Any] | None = None) -> None:
        self.policy = policy
        self.config = config or ServerConfig()
        self.metadata = dict(metadata) if metadata is not None else policy_metadata(policy)
        self.metadata.update(max_message_bytes=self.config.max_message_bytes, max_batch=self.config.max_batch,
                             max_steps=self.config.max_steps, max_request_steps=self.config.max_request_steps)
        self._metadata_bytes = pack(self.metadata)
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="omega0-policy")
        # Decoding (bounded by the structure limits) runs here, never on the event loop.
        self._decode_pool = concurrent.futures.ThreadPoolExecutor(max_workers=2, thread_name_prefix="omega0-decode")
        self._max_str_bytes = max(MAX_STR_BYTES, 4 * self.config.max_task_chars)  # UTF-8: <= 4 bytes a char
        self._ids = itertools.count(1)
        self.clients = 0
        self.errors = 0
        self.port: int | None = None
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_event: asyncio.Event | None = None

    # ------------------------------------------------------------------ lifecycle
    @property
    def url(self) -> str:
        return f"ws://{self.config.host}:{self.port}"

    def start(self, timeout: float = 10.0) -> PolicyServer:
        """Serve from a background thread; returns once the socket is bound."""
        ready = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            try:
                asyncio.run(self._main(ready))
            except BaseException as exc:  # report bind errors to the caller
                failure.append(exc)
                ready.set()

        self._thread = threading.Thread(target=run, name="omega0-policy-server", daemon=True)
        self._thread.start()
        if not ready.wait(timeout):
            raise TimeoutError(f"policy server did not start within {timeout} s")
        if failure:
            raise failure[0]
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop_event is not None:
            self._loop.call_soon_threadsafe(self._stop_event.set)
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._decode_pool.shutdown(wait=True, cancel_futures=True)

    def serve_forever(self) -> None:
        """Serve in this thread until interrupted (Ctrl-C)."""
        try:
            asyncio.run(self._main(None))
        except KeyboardInterrupt:
            logger.info("policy server interrupted")
        finally:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._decode_pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> PolicyServer:
        return self.start() if self._thread is None else self

    def __exit__(self, *exc) -> None:
        self.stop()

    async def _main(self, ready: threading.Event | None) -> None:
        from websockets.asyncio.server import serve  # lazy: the network stack only for the server and client

        self._loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        async with serve(
            self._handler,
            self.config.host,
            self.config.port,
            process_request=self._process_request,
            max_size=2 * self.config.max_message_bytes,
            compression=None,  # images do not deflate; compression only adds latency
            ping_interval=20,
            ping_timeout=60,
        ) as server:
            self.port = server.sockets[0].getsockname()[1]
            logger.info("policy server listening on %s (%s, horizon %s)", self.url,
                        self.metadata["embodiment"], self.metadata["horizon"])
            if self.config.api_key is None and not _is_loopback(self.config.host):
                logger.warning("policy server on %s has NO API key: anyone who can reach this port can drive the "
                               "policy; set an API key, or bind 127.0.0.1", self.url)
            if ready is not None:
                ready.set()
            await self._stop_event.wait()

    # ------------------------------------------------------------------ HTTP side
    def _process_request(self, connection, request):
        if request.path.split("?")[0] == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "ok\n")
        key = self.config.api_key
        if key is not None:
            auths = request.headers.get_all("Authorization")
            keys = request.headers.get_all("X-API-Key")
            if len(auths) > 1 or len(keys) > 1:  # ambiguous: which one counts? (also: no HTTP 500)
                return connection.respond(http.HTTPStatus.BAD_REQUEST,
                                          "send one Authorization or one X-API-Key header, not several\n")
            auth = auths[0] if auths else ""
            given = auth[7:] if auth.startswith("Bearer ") else (keys[0] if keys else "")
            if not hmac.compare_digest(given.encode(), key.encode()):
                return connection.respond(http.HTTPStatus.UNAUTHORIZED, "missing or wrong API key\n")
        if self.clients >= self.config.max_clients:
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "too many clients\n")
        return None

    # ------------------------------------------------------------------ WebSocket side
    async def _handler(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed  # lazy: the network stack only for the server and client

        session = _Session(id=next(self._ids))
        self.clients += 1
        logger.info("client %d connected from %s", session.id, ws.remote_address)
        try:
            await ws.send(self._metadata_bytes)
            while True:
                try:
                    raw = await asyncio.wait_for(ws.recv(), self.config.idle_timeout_s)
                except TimeoutError:
                    logger.info("client %d: idle for %s s; closing", session.id, self.config.idle_timeout_s)
                    await ws.close(code=1001, reason=f"idle for {self.config.idle_timeout_s} s")
                    break
                received = time.perf_counter()
                reply = await self._reply(raw, session, received)
                await ws.send(pack(reply))
        except ConnectionClosed:
            pass
        except Exception:  # never let one connection take the server down
            logger.exception("client %d: unexpected failure; closing this connection", session.id)
        finally:
            self.clients -= 1
            if session.executor is not None:
                session.executor.close()
            logger.info("client %d disconnected after %d requests", session.id, session.requests)

    async def _reply(self, raw, session: _Session, received: float) -> dict[str, Any]:
        session.requests += 1
        msg_id = None
        try:
            msg = await asyncio.get_running_loop().run_in_executor(
                self._decode_pool, self._decode, raw)
            msg_id = msg.get("id")
            if msg_id is not None and (not isinstance(msg_id, int) or isinstance(msg_id, bool)):
                msg_id = None
                raise ProtocolError("'id' must be an integer")
            protocol = msg.get("protocol", PROTOCOL_VERSION)
            if protocol != PROTOCOL_VERSION or isinstance(protocol, bool):
                raise ProtocolError(f"the client speaks protocol {protocol!r}, this server {PROTOCOL_VERSION}; run "
                                    "the same omega0 version on both sides (the units of 'infer' differ)")
            kind = msg.get("type")
            handler = {"infer": self._infer, "reset": self._reset, "act": self._act, "ping": self._ping,
                       "metadata": self._meta}.get(kind) if isinstance(kind, str) else None
            if handler is None:
                raise ProtocolError(f"unknown message type {kind!r}; expected one of infer, reset, act, ping, metadata")
            reply = await handler(msg, session, received)
        except ProtocolError as exc:
            self.errors += 1
            return {"type": "error", "id": msg_id, "error": str(exc)}
        except Exception as exc:
            self.errors += 1
            logger.exception("client %d: request failed", session.id)
            return {"type": "error", "id": msg_id, "error": f"internal error: {type(exc).__name__}: {exc}"}
        reply["id"] = msg_id
        reply.setdefault("timing", {})["server_ms"] = 1e3 * (time.perf_counter() - received)
        return reply

    def _decode(self, raw) -> dict[str, Any]:
        return unpack(raw, self.config.max_message_bytes, max_elements=self.config.max_elements,
                      max_str_bytes=self._max_str_bytes)

    async def _run(self, fn, *args) -> tuple[Any, float, float]:
        """Run fn on the policy worker; returns (result, queue_ms, run_ms)."""
        submitted = time.perf_counter()

        def timed():
            started = time.perf_counter()
            return fn(*args), started, time.perf_counter()

        result, started, done = await asyncio.get_running_loop().run_in_executor(self._pool, timed)
        return result, 1e3 * (started - submitted), 1e3 * (done - started)

    async def _ping(self, msg, session, received):
        return {"type": "pong"}

    async def _meta(self, msg, session, received):
        return dict(self.metadata)

    async def _infer(self, msg, session, received):
        obs, batch = self._observation(msg.get("observation"), batched=True)
        H = self.metadata["horizon"]
        prefix = optional_array(msg, "prefix", (batch, None, ACTION_DIM), max_len=H)
        noise = optional_array(msg, "noise", (batch, H, ACTION_DIM))
        steps = msg.get("steps")
        if steps is not None and (not isinstance(steps, int) or isinstance(steps, bool)
                                  or not 1 <= steps <= self.config.max_steps):
            raise ProtocolError(f"'steps' must be an integer in [1, {self.config.max_steps}] or absent, got {steps!r} "
                                "(the server's --max-steps)")
        if steps is not None and steps * batch > self.config.max_request_steps:
            raise ProtocolError(f"'steps' {steps} x batch {batch} = {steps * batch} exceeds the server's limit of "
                                f"{self.config.max_request_steps} per request (--max-request-steps); send fewer "
                                "steps or a smaller batch")
        decode_ms = 1e3 * (time.perf_counter() - received)
        actions, queue_ms, infer_ms = await self._run(self._sample, obs, prefix, noise, steps, batch)
        return {"type": "actions", "actions": actions,
                "timing": {"decode_ms": decode_ms, "queue_ms": queue_ms, "infer_ms": infer_ms}}

    async def _reset(self, msg, session, received):
        task = msg.get("task")
        if not isinstance(task, str) or not task:
            raise ProtocolError("'task' must be a non-empty string")
        self._check_task_length("'task'", task)
        seed = msg.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
            raise ProtocolError(f"'seed' must be a non-negative integer, got {seed!r}")
        overrides = msg.get("executor") or {}
        if not isinstance(overrides, dict):
            raise ProtocolError("'executor' must be a map of ExecutorConfig fields")
        allowed = {"execute", "prefix", "max_prefix", "overlap", "expected_delay", "steps"}
        unknown = set(overrides) - allowed
        if unknown:
            raise ProtocolError(f"'executor': unknown or fixed fields {sorted(unknown)}; allowed: {sorted(allowed)}")
        for k, v in overrides.items():
            if not (v is None or (isinstance(v, int) and not isinstance(v, bool))):
                raise ProtocolError(f"'executor.{k}' must be an integer or null, got {v!r}")
        steps = overrides.get("steps")
        if steps is not None and not 1 <= steps <= self.config.max_steps:  # the bound "infer" applies
            raise ProtocolError(f"'executor.steps' must be an integer in [1, {self.config.max_steps}] or null, "
                                f"got {steps!r}")
        try:
            # hang_timeout_s=None: the session's executor runs on the server's single worker and must
            # never call the (not thread-safe) policy from a thread of its own
            config = dataclasses.replace(self.config.executor, horizon=self.metadata["horizon"], hang_timeout_s=None,
                                         **overrides)
        except (TypeError, ValueError) as exc:
            raise ProtocolError(f"'executor': {exc}") from None
        if session.executor is not None:
            session.executor.close()
        session.executor = RecedingHorizonExecutor(_SessionPolicy(self.policy), config, seed=seed)
        session.stopped = None
        _, queue_ms, run_ms = await self._run(session.executor.reset, task)
        return {"type": "reset", "timing": {"queue_ms": queue_ms, "infer_ms": run_ms}}

    async def _act(self, msg, session, received):
        if session.executor is None and session.stopped is not None:
            raise ProtocolError(f"the episode was ended by the safety guard ({session.stopped}); send 'reset' to "
                                "start a new one")
        if session.executor is None:
            raise ProtocolError("'act' before 'reset': send {'type': 'reset', 'task': ...} first")
        obs, _ = self._observation(msg.get("observation"), batched=False)
        decode_ms = 1e3 * (time.perf_counter() - received)
        step = session.executor.step
        try:
            action, queue_ms, infer_ms = await self._run(session.executor.act, obs)
        except SafetyStop as exc:  # the episode is over: say so, and how to go on
            session.executor.close()
            session.executor, session.stopped = None, str(exc)
            raise ProtocolError(f"safety stop: {exc}; the episode is over: send 'reset' to start a new one") from None
        action = np.asarray(action, dtype=np.float32)
        if not np.all(np.isfinite(action)):
            raise ProtocolError(f"step {step}: the executor produced a non-finite action; not sent")
        return {"type": "action", "action": action, "step": step,
                "timing": {"decode_ms": decode_ms, "queue_ms": queue_ms, "infer_ms": infer_ms}}

    # ------------------------------------------------------------------ validation and inference
    def _observation(self, obs, batched: bool) -> tuple[dict[str, Any], int]:
        """Check an observation against the metadata; returns (numpy obs, batch size)."""
        return check_observation(obs, batched, self.metadata, max_batch=self.config.max_batch,
                                 required_views=self._required_views, check_task=self._check_task_length)

    def _check_task_length(self, name: str, task: str) -> None:
        if len(task) > self.config.max_task_chars:
            raise ProtocolError(f"{name}: {len(task)} characters, longer than the limit of "
                                f"{self.config.max_task_chars} (ServerConfig.max_task_chars)")

    def _required_views(self, tasks: list[str]) -> set[str]:
        cfg = getattr(self.policy, "config", None)
        if cfg is not None and hasattr(cfg, "view_for_task"):
            return {cfg.view_for_task(t) for t in tasks}
        return set(self.metadata["views"])

    def _sample(self, obs: dict[str, Any], prefix, noise, steps, batch: int) -> np.ndarray:
        import torch  # lazy: torch only where tensors are needed

        tobs = {k: (torch.from_numpy(np.array(v)) if isinstance(v, np.ndarray) else v) for k, v in obs.items()}
        kwargs: dict[str, Any] = {}
        if prefix is not None:
            kwargs["prefix"] = torch.from_numpy(prefix)
        if noise is not None:
            kwargs["noise"] = torch.from_numpy(noise)
        if steps is not None:
            kwargs["steps"] = steps
        with torch.inference_mode():
            out = self.policy.sample_actions(tobs, **kwargs)
        if hasattr(out, "detach"):
            out = out.detach().to("cpu", torch.float32).numpy()
        out = np.asarray(out, dtype=np.float32)
        want = (batch, self.metadata["horizon"], ACTION_DIM)
        if out.shape != want:
            raise RuntimeError(f"policy returned actions of shape {out.shape}, expected {want}")
        bad = ~np.isfinite(out)
        if bad.any():  # a non-finite chunk is an error reply, never data
            logger.warning("policy returned %d non-finite action values of %d; replying with an error",
                           bad.sum(), bad.size)
            raise ProtocolError(f"the policy returned non-finite actions ({int(bad.sum())} of {bad.size} values "
                                "NaN or inf); the observation is probably far outside the training range")
        return out


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may resolve to anything
        return False
