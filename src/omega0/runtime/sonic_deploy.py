"""`omega0 deploy sonic`: the receding-horizon executor above SONIC's released deploy, over ZMQ.

    thread        rate    does
    policy loop   30 Hz   newest g1_debug state (+ camera) -> executor.act -> TokenFeed.push
    streamer      50 Hz   TokenFeed.take -> "pose" v4 (token_state, frame_index + 1, Dex3 hands)

The two meet only in the `TokenFeed` (omega0.runtime.sonic_safety): the 30 Hz latents leave as
50 Hz tokens interpolated between them, a latent with |z| > 1.25 is refused (held), and a
stall is visible to the streamer alone, which keeps its rate whatever the policy does:

    no new token   0 - 200 ms   the last token again (SONIC's own decoder keeps balancing)
                   > 200 ms     the same, with a warning
                   > timeout_s  FALLBACK: `command` stop (SONIC leaves control and writes its
                                damping-only command); no token is sent after it

The fallback also fires when the policy raises, when the robot state stops arriving, when
the run ends, and on Ctrl-C. Before the first token the streamer sends nothing; after it,
`command` start with planner = 0 (streamed tokens drive SONIC) unless `send_start` is off.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from omega0.data.keys import STATE, TASK
from omega0.embodiment import LATENT_DIM, get_embodiment
from omega0.runtime.controllers import _torso_rot6d
from omega0.runtime.sonic_safety import EMPTY, TIMEOUT, FeedConfig, Ticker, TokenFeed
from omega0.runtime.sonic_zmq import SonicRobotState, hand_to_dex3

logger = logging.getLogger(__name__)

SONIC_EMBODIMENT = "g1_dex3"  # SONIC's ZMQ protocol carries Dex3 hands (7 joints each)


@dataclass(frozen=True)
class DeployConfig:
    policy_fps: float = 30.0
    stream_fps: float = 50.0
    timeout_s: float = 1.0  # no new latent this long: SONIC stop (damping)
    state_timeout_s: float = 1.0  # no robot state this long (once started): SONIC stop
    first_state_timeout_s: float = 10.0  # waiting for SONIC's first g1_debug message
    send_start: bool = True
    stop_repeats: int = 3

    def __post_init__(self) -> None:
        if not (0 < self.policy_fps <= self.stream_fps):
            raise ValueError(f"DeployConfig needs 0 < policy_fps <= stream_fps, got {self.policy_fps}, "
                             f"{self.stream_fps}")
        for name in ("timeout_s", "state_timeout_s", "first_state_timeout_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DeployConfig.{name} must be positive, got {getattr(self, name)}")
        if self.timeout_s <= 0.2:
            raise ValueError(f"DeployConfig.timeout_s must exceed SONIC's 0.2 s token warning, got {self.timeout_s}")


def robot_state_vector(s: SonicRobotState, embodiment: str = SONIC_EMBODIMENT) -> np.ndarray:
    """g1_debug -> the embodiment state [body joints (MuJoCo order), Dex3 hands, torso rot6d]."""
    emb = get_embodiment(embodiment)
    if emb.num_hand_joints != 14:
        raise ValueError(f"embodiment {embodiment!r} has {emb.num_hand_joints} hand joints; SONIC's state "
                         f"carries Dex3 hands (7 + 7), i.e. embodiment {SONIC_EMBODIMENT!r}")
    quat = s.torso_quat if s.torso_quat is not None else s.base_quat
    state = np.concatenate([s.body_q, s.left_hand_q, s.right_hand_q]).astype(np.float32)
    state = np.concatenate([state, _torso_rot6d(quat)])
    assert state.shape == (emb.state_dim,)
    return state


class TokenStreamer:
    """The 50 Hz side: one `pose` message per tick from the feed; the fallback on a timeout."""

    def __init__(self, link, feed: TokenFeed, config: DeployConfig, sleep: Callable[[float], None] = time.sleep):
        self.link, self.feed, self.config = link, feed, config
        self.frame_index = 0
        self.sent = 0
        self.reason: str | None = None  # why the fallback fired
        self._lock = threading.Lock()
        self.ticker = Ticker(self.tick, config.stream_fps, clock=feed.clock, sleep=sleep, name="sonic-stream")
        self.send_times: list[float] = []

    @property
    def stopped(self) -> bool:
        return self.reason is not None

    def tick(self) -> bool:
        with self._lock:
            if self.reason is not None:
                return False
            token, hand, status = self.feed.take()
            if status == TIMEOUT:
                self._fallback_locked(f"no new latent for more than {self.config.timeout_s:.2f} s (policy stalled)")
                return False
            if status == EMPTY:
                return True
            left, right = hand_to_dex3(hand)
            self.link.send_token(token, self.frame_index, left, right)
            self.send_times.append(self.feed.clock())
            self.frame_index += 1
            self.sent += 1
            return True

    def fallback(self, reason: str) -> None:
        with self._lock:
            self._fallback_locked(reason)

    def _fallback_locked(self, reason: str) -> None:
        if self.reason is not None:
            return
        self.reason = reason
        logger.error("SONIC fallback: %s -> command stop (SONIC's damping-only command)", reason)
        for _ in range(self.config.stop_repeats):
            try:
                self.link.send_command(start=False, stop=True, planner=False)
            except Exception:  # noqa: BLE001 - nothing else can be sent; SONIC's own timeouts remain
                logger.exception("could not send SONIC's stop command")
                break

    def start(self) -> None:
        self.feed.start_clock()
        self.ticker.start()

    def join(self) -> None:
        self.ticker.stop()


@dataclass
class DeployStats:
    steps: int = 0
    tokens: int = 0
    refused: int = 0
    stopped: str | None = None


class SonicDeployment:
    """Runs `executor` (a RecedingHorizonExecutor over a local or remote policy) against SONIC."""

    def __init__(self, executor, link, observe: Callable[[np.ndarray], dict[str, Any]],
                 config: DeployConfig | None = None, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.executor, self.link, self.observe = executor, link, observe
        self.config = config or DeployConfig()
        if abs(float(executor.config.fps) - self.config.policy_fps) > 1e-6:
            raise ValueError(f"the executor runs at {executor.config.fps} Hz, the deployment at "
                             f"{self.config.policy_fps} Hz")
        emb = getattr(getattr(executor.policy, "norm_stats", None), "embodiment", None)
        emb = getattr(emb, "name", emb)
        if emb is not None and emb != SONIC_EMBODIMENT:
            raise ValueError(f"the policy was trained for embodiment {emb!r}; SONIC's ZMQ protocol drives a G1 with "
                             f"Dex3 hands ({SONIC_EMBODIMENT!r})")
        self.clock, self.sleep = clock, sleep
        self.feed = TokenFeed(FeedConfig(policy_fps=self.config.policy_fps, decoder_fps=self.config.stream_fps,
                                         timeout_s=self.config.timeout_s), clock=clock)
        self.streamer = TokenStreamer(link, self.feed, self.config, sleep=sleep)

    def _wait_state(self, timeout_s: float) -> SonicRobotState | None:
        return self.link.read_state(timeout_s)

    def _observation(self, state_msg, task: str) -> dict:
        """The policy's observation: the robot's state vector, the task and what `observe` adds."""
        state = robot_state_vector(state_msg)
        obs = dict(self.observe(state))
        obs.setdefault(STATE, state)
        obs.setdefault(TASK, task)
        return obs

    def _start_stream(self) -> None:
        """The 50 Hz token stream starts with the first latent (and, with send_start, SONIC's start command)."""
        self.streamer.start()
        if self.config.send_start:
            for _ in range(self.config.stop_repeats):
                self.link.send_command(start=True, stop=False, planner=False)

    def run(self, task: str, max_steps: int | None = None,
            should_stop: Callable[[], bool] | None = None) -> DeployStats:
        stats = DeployStats()
        cfg = self.config
        state_msg = self._wait_state(cfg.first_state_timeout_s)
        if state_msg is None:
            raise TimeoutError(f"no robot state ('g1_debug') from SONIC in {cfg.first_state_timeout_s:.0f} s: is "
                               "its deploy running with ZMQ output, and --robot pointing at it?")
        last_state_t = self.clock()
        self.executor.reset(task)
        period = 1.0 / cfg.policy_fps
        started = False
        try:
            nxt = self.clock()
            while max_steps is None or stats.steps < max_steps:
                if self.streamer.stopped or (should_stop is not None and should_stop()):
                    break
                newer = self._wait_state(0.0)
                if newer is not None:
                    state_msg, last_state_t = newer, self.clock()
                elif self.clock() - last_state_t > cfg.state_timeout_s:
                    self.streamer.fallback(f"no robot state for more than {cfg.state_timeout_s:.2f} s")
                    break
                action = np.asarray(self.executor.act(self._observation(state_msg, task)), dtype=np.float64)
                if self.streamer.stopped:  # the stream gave up while the policy was busy
                    break
                if not self.feed.push(action[:LATENT_DIM], action[LATENT_DIM:]):
                    stats.refused += 1
                stats.steps += 1
                if not started:
                    self._start_stream()
                    started = True
                nxt += period
                slack = nxt - self.clock()
                if slack > 0:
                    self.sleep(slack)
                elif slack < -period:
                    nxt = self.clock()
        except BaseException as exc:
            self.streamer.fallback(f"{type(exc).__name__} in the policy loop: {exc}")
            raise
        finally:
            self.streamer.fallback("deployment ended")
            self.streamer.join()
            stats.tokens = self.streamer.sent
            stats.refused = self.feed.refused
            stats.stopped = self.streamer.reason
        return stats
