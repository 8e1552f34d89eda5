"""What keeps a G1 safe when omega0 feeds SONIC: the token feed, the gains, the fallbacks.

SONIC's released deploy runs its decoder on its own 50 Hz thread, whatever the policy above
it does. This module gives omega0's two SONIC paths the same shape:

    policy loop, 30 Hz ──push(latent)──► TokenFeed ──take(now), 50 Hz──► decoder / ZMQ stream
                                          │ the 30 Hz latents as 50 Hz ticks (LatentResampler)
                                          │ |token| > 1.25 refused (SONIC's bound), non-finite refused
                                          │ no new tick: hold the last token
                                          │   for > 200 ms: warn (SONIC's TOKEN_TIMEOUT_MS)
                                          │   for > timeout_s: TIMEOUT -> the fallback

`SonicDecoderLoop` (the in-process ONNX path) then has three phases, one command per tick:

    RAMP   3 s: q_target = (1-r) q_start + r default_angles, r = t / 3 s   (SONIC's InitControl)
    RUN    q_target from the decoder on the latest token, SONIC's kp / kd per joint
    DAMP   kp = 0, kd = 8, q = dq = tau = 0 on every motor                 (CreateDampingCommand)
           entered on a token timeout, stop(), or any exception in a tick; never left.

All timing reads an injected clock, so tests drive ticks with a fake one.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

logger = logging.getLogger(__name__)

SONIC_TOKEN_BOUND = 1.25  # run_vla_inference.py: a chunk with any |token| above this is skipped
SONIC_STALE_WARN_S = 0.2  # g1_deploy_onnx_ref.cpp TOKEN_TIMEOUT_MS
SONIC_RAMP_S = 3.0  # g1_deploy_onnx_ref.cpp duration_ of the INIT ramp
SONIC_DAMPING_KD = 8.0  # CreateDampingCommand: kp 0, kd 8

# policy_parameters.hpp: stiffness = armature * w^2, damping = 2 * zeta * armature * w, w = 2π·10 Hz,
# zeta = 2; ankles and waist roll/pitch use twice the 5020's gains. MuJoCo joint order.
_ARMATURE = {"5020": 0.003609725, "7520_14": 0.010177520, "7520_22": 0.025101925, "4010": 0.00425}
_GAIN_MOTORS = (["7520_22", "7520_22", "7520_14", "7520_22", "2x5020", "2x5020"] * 2
                + ["7520_14", "2x5020", "2x5020"]
                + ["5020", "5020", "5020", "5020", "5020", "4010", "4010"] * 2)


def _gains() -> tuple[np.ndarray, np.ndarray]:
    w, zeta = 10.0 * 2.0 * np.pi, 2.0
    kp, kd = [], []
    for m in _GAIN_MOTORS:
        mult, name = (2.0, m[2:]) if m.startswith("2x") else (1.0, m)
        kp.append(mult * _ARMATURE[name] * w * w)
        kd.append(mult * 2.0 * zeta * _ARMATURE[name] * w)
    return np.array(kp), np.array(kd)


SONIC_KP, SONIC_KD = _gains()


@dataclass(frozen=True)
class FeedConfig:
    policy_fps: float = 30.0
    decoder_fps: float = 50.0
    resample: str = "linear"
    token_bound: float = SONIC_TOKEN_BOUND
    warn_after_s: float = SONIC_STALE_WARN_S
    timeout_s: float = 1.0  # no new token this long: the fallback (damping / SONIC stop)
    max_queue: int = 3  # ticks buffered ahead; older ones are dropped (latency stays bounded)

    def __post_init__(self) -> None:
        if not self.token_bound > 0:
            raise ValueError(f"FeedConfig.token_bound must be positive, got {self.token_bound}")
        if not 0 < self.warn_after_s <= self.timeout_s:
            raise ValueError(f"FeedConfig needs 0 < warn_after_s <= timeout_s, got {self.warn_after_s}, "
                             f"{self.timeout_s}")
        if self.max_queue < 1:
            raise ValueError(f"FeedConfig.max_queue must be >= 1, got {self.max_queue}")


NEW, HOLD, STALE, TIMEOUT, EMPTY = "new", "hold", "stale", "timeout", "empty"


class LatentResampler:
    """Streams 30 Hz latents out as 50 Hz decoder ticks (causal)."""

    def __init__(self, src_fps: float, dst_fps: float, mode: str = "linear") -> None:
        self.src_fps, self.dst_fps, self.mode = float(src_fps), float(dst_fps), mode
        self.reset()

    def reset(self) -> None:
        self._step = 0  # policy steps consumed
        self._tick = 0  # decoder ticks emitted
        self._prev: np.ndarray | None = None

    def push(self, latent: np.ndarray) -> list[np.ndarray]:
        """The decoder ticks that fall in this policy step, with their latents."""
        latent = np.asarray(latent, dtype=np.float64)
        prev = latent if self._prev is None else self._prev
        n = self._step
        out = []
        # tick k lives at k/dst; this step covers [n/src, (n+1)/src); exact integer comparison
        while self._tick * self.src_fps < (n + 1) * self.dst_fps - 1e-9:
            if self.mode == "hold":
                out.append(latent.copy())
            else:
                frac = (self._tick / self.dst_fps) * self.src_fps - n + 1.0 / (self.dst_fps / self.src_fps)
                frac = min(max(frac, 0.0), 1.0)  # reaches the new latent at the step's last tick
                out.append(prev + frac * (latent - prev))
            self._tick += 1
        self._step += 1
        self._prev = latent
        return out


class TokenFeed:
    """Thread-safe hand-over of latents from the policy loop to a 50 Hz consumer."""

    def __init__(self, config: FeedConfig | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config or FeedConfig()
        self.clock = clock
        self._resampler = LatentResampler(self.config.policy_fps, self.config.decoder_fps, self.config.resample)
        self._ticks: collections.deque = collections.deque()
        self._lock = threading.Lock()
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # (token, hand) last handed out
        self._last_new: float | None = None
        self._next_warn = 0.0
        self.refused = 0
        self.dropped = 0
        self.holds = 0

    def problem(self, latent: np.ndarray) -> str | None:
        latent = np.asarray(latent, dtype=np.float64)
        if not np.all(np.isfinite(latent)):
            return "token is not finite"
        peak = float(np.max(np.abs(latent))) if latent.size else 0.0
        if peak > self.config.token_bound:
            return f"|token| max {peak:.3f} > {self.config.token_bound} (SONIC's action bound)"
        return None

    def push(self, latent: np.ndarray, hand: np.ndarray) -> bool:
        """One policy step's latent (64,) and hands (2,). False (and logged) if refused."""
        latent = np.asarray(latent, dtype=np.float64).reshape(-1)
        why = self.problem(latent)
        if why is not None:
            self.refused += 1
            logger.warning("SONIC token refused (%s); holding the last one", why)
            return False
        hand = np.asarray(hand, dtype=np.float64).reshape(-1)
        with self._lock:
            for tok in self._resampler.push(latent):
                self._ticks.append((tok, hand.copy()))
            while len(self._ticks) > self.config.max_queue:
                self._ticks.popleft()
                self.dropped += 1
        return True

    def start_clock(self) -> None:
        """Count staleness from now (the consumer starts running)."""
        self._last_new = self.clock()

    def take(self) -> tuple[np.ndarray | None, np.ndarray | None, str]:
        """(token, hand, status) for this tick: NEW, HOLD/STALE (the last one again), TIMEOUT, or
        EMPTY (nothing has ever arrived, within the timeout)."""
        now = self.clock()
        if self._last_new is None:
            self._last_new = now
        with self._lock:
            item = self._ticks.popleft() if self._ticks else None
        if item is not None:
            self.last, self._last_new = item, now
            return item[0], item[1], NEW
        age = now - self._last_new
        if age > self.config.timeout_s:
            return None, None, TIMEOUT
        if self.last is None:
            return None, None, EMPTY
        self.holds += 1
        if age > self.config.warn_after_s:
            if now >= self._next_warn:
                logger.warning("no new SONIC token for %.0f ms: holding the last one (fallback after %.0f ms)",
                               1e3 * age, 1e3 * self.config.timeout_s)
                self._next_warn = now + 1.0
            return self.last[0], self.last[1], STALE
        return self.last[0], self.last[1], HOLD


class Ticker:
    """Calls `tick()` at `fps` on a thread until it returns False or `stop()`; deadline pacing
    (next += period), resynchronised after a miss of more than one period."""

    def __init__(self, tick: Callable[[], bool], fps: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, name: str = "sonic-50hz") -> None:
        self._tick, self.period, self.clock, self.sleep = tick, 1.0 / fps, clock, sleep
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.name = name
        self.late = 0
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        nxt = self.clock()
        try:
            while not self._stop.is_set():
                if not self._tick():
                    break
                nxt += self.period
                slack = nxt - self.clock()
                if slack > 0:
                    self.sleep(slack)
                elif slack < -self.period:
                    self.late += 1
                    nxt = self.clock()
        except BaseException as exc:  # noqa: BLE001 - recorded; the owner's fallback ran in tick
            self.error = exc
            logger.exception("%s thread died", self.name)

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


# --------------------------------------------------------------------------- the ONNX path's loop
@dataclass
class MotorCommand:
    """One command for the 29 body motors (MuJoCo order) and the hands."""

    q: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    dq: np.ndarray = field(default_factory=lambda: np.zeros(29))
    tau: np.ndarray = field(default_factory=lambda: np.zeros(29))
    hand: np.ndarray | None = None  # the policy's 2 hand commands in [0, 1]; None: leave the hands
    damping: bool = False


def damping_command(n: int = 29) -> MotorCommand:
    return MotorCommand(q=np.zeros(n), kp=np.zeros(n), kd=np.full(n, SONIC_DAMPING_KD), damping=True)


RAMP, RUN, DAMP = "ramp", "run", "damp"


class SonicDecoderLoop:
    """The 50 Hz body loop of the in-process path. `decode(token, hand) -> q_target (29,)` runs the
    decoder (it reads the robot itself); `read_q()` the joint angles; `write(MotorCommand)` sends."""

    def __init__(self, feed: TokenFeed, decode: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 read_q: Callable[[], np.ndarray], write: Callable[[MotorCommand], None],
                 default_angles: np.ndarray, kp: np.ndarray = SONIC_KP, kd: np.ndarray = SONIC_KD,
                 ramp_s: float = SONIC_RAMP_S, fps: float = 50.0) -> None:
        self.feed, self.decode, self.read_q, self.write = feed, decode, read_q, write
        self.default = np.asarray(default_angles, dtype=np.float64)
        self.kp, self.kd = np.asarray(kp, dtype=np.float64), np.asarray(kd, dtype=np.float64)
        self.ramp_s, self.fps = float(ramp_s), float(fps)
        self.clock = feed.clock
        self.phase = RAMP
        self.reason: str | None = None  # why DAMP was entered
        self.ticks = 0
        self._ramp_t = 0.0
        self._q0: np.ndarray | None = None
        self._lock = threading.Lock()
        self.ticker: Ticker | None = None

    def damp(self, reason: str) -> None:
        """Damping-only from now on (idempotent); the command goes out at once."""
        with self._lock:
            first = self.phase != DAMP
            self.phase = DAMP
            if first:
                self.reason = reason
                logger.error("SONIC decoder loop: damping-only command (%s)", reason)
        if first:
            try:
                self.write(damping_command(len(self.default)))
            except Exception:  # noqa: BLE001 - the robot side failed too; nothing more to send
                logger.exception("could not write the damping command")

    def tick(self) -> bool:
        """One 50 Hz step. False once damping (the thread may end; the last command stays)."""
        try:
            return self._tick()
        except Exception as exc:  # noqa: BLE001 - any failure in a tick means damping
            self.damp(f"{type(exc).__name__}: {exc}")
            return False

    def _tick(self) -> bool:
        if self.phase == DAMP:
            self.write(damping_command(len(self.default)))
            return False
        self.ticks += 1
        if self.phase == RAMP:
            if self._q0 is None:
                self._q0 = np.asarray(self.read_q(), dtype=np.float64).copy()
            self._ramp_t += 1.0 / self.fps
            r = min(self._ramp_t / self.ramp_s, 1.0) if self.ramp_s > 0 else 1.0
            self.write(MotorCommand(q=(1.0 - r) * self._q0 + r * self.default, kp=self.kp, kd=self.kd))
            if r >= 1.0:
                with self._lock:
                    if self.phase == RAMP:
                        self.phase = RUN
                self.feed.start_clock()
            return True
        token, hand, status = self.feed.take()
        if status == TIMEOUT:
            self.damp(f"no new token for more than {self.feed.config.timeout_s:.2f} s")
            return False
        if status == EMPTY:  # nothing yet: keep standing at the default pose
            self.write(MotorCommand(q=self.default.copy(), kp=self.kp, kd=self.kd))
            return True
        q = np.asarray(self.decode(token, hand), dtype=np.float64)
        if q.shape != self.default.shape or not np.all(np.isfinite(q)):
            raise ValueError(f"decoder produced joint targets of shape {q.shape} or non-finite values")
        with self._lock:
            if self.phase != RUN:
                return False
            self.write(MotorCommand(q=q, kp=self.kp, kd=self.kd, hand=hand))
        return True

    def start(self, sleep: Callable[[float], None] = time.sleep) -> None:
        self.ticker = Ticker(self.tick, self.fps, clock=self.clock, sleep=sleep, name="sonic-decoder")
        self.ticker.start()

    def stop(self, reason: str = "stop requested") -> None:
        self.damp(reason)
        if self.ticker is not None:
            self.ticker.stop()
