"""Receding-horizon execution of action chunks (paper §Real-World Deployment, App. B).

Timing contract (H = horizon 25, K = execute 8, M = prefix, O = overlap, d = delay),
one column per control step at `fps`; update i observes at step s_i = i*K:

    step          s_i                  s_i+K                       s_i+H-1
                   |                     |                            |
    observe        o_i                   o_i+1
    chunk i        [a0 a1 ... a7 | a8 ... a8+M-1 | ...               a24]
    executed        ^^^^^^^^^^^^    (first K, sync: from s_i)
    next prefix                    [a8 ... a8+M-1]  = clean prefix of chunk i+1
    chunk i+1                      [p0 ... pM-1 | b_M ... b_M+O-1 | ... ]
    blended                                       (1-α_j)·a_{K+M+j} + α_j·b_{M+j}
                                                  α_j = (j+1)/(O+1), j = 0..O-1

Asynchronous (`AsyncExecutor`): inference of chunk i+1 starts at s_i+K and takes d steps
while chunk i keeps executing; the new chunk is time-aligned with its observation, so
its first d actions lie in the past and are skipped, never replayed:

    step         s = s_i+K        s+d                  s+K (next update)
    chunk i      ..a_K ... a_K+d-1 | a_K+d ...
    chunk i+1      [p0 ... pd-1    | b_d b_d+1 ... ]     (M = d: the prefix is exactly
                    skipped (passed)  executed from s+d    what runs during inference;
                                                           blending starts at max(d, M))

This needs d <= K (a result before the next update) and K <= H - d (the chunk lasts
until the next result arrives); other configurations are refused.

Where d comes from. On the robot (`simulated_delay=None`): measured wall-clock latency
(sync: ceil(latency * fps), the steps that would pass while the robot waits; async: the
steps between observation and arrival). In simulation, `simulated_delay` fixes d in control
steps and no clock enters any decision, so a rollout depends only on the policy, the seed
and the settings, never on the machine's load:

    automatic prefix  M = min(max_prefix, max(1, d))        (sync and async)
    async arrival     chunk observed at s is taken up at exactly s + d (inference inline)
    deadline_s        dropped iff d / fps > deadline_s, while a chunk runs (no timeout)

A hang. On the robot path (no `simulated_delay`) inference runs on a worker thread and a
synchronous `act()` waits for it at most `hang_timeout_s` (default 5 s) even with no
`deadline_s`: past it, `act()` returns at once, the current chunk continues while it covers
the step and a held command otherwise (counted towards `SafetyConfig.max_hold_steps`), so a
policy that hangs ends in `SafetyStop`, never in an `act()` that does not return.

Everything is done in NORMALIZED space, with `policy.norm_stats`: each observation's state is
normalized exactly once, in `_policy_observation`, before the policy sees it, and each command
(the policy's output is normalized) is denormalized exactly once, in `CommandGuard.filter`. The noise of
every update comes from one seeded generator, so with a fixed `prefix` or a
`simulated_delay` the executor is deterministic given its seed.
"""

from __future__ import annotations

import collections
import concurrent.futures
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from omega0.data.keys import FPS, STATE, TASK, VIEW_KEYS
from omega0.embodiment import ACTION_DIM
from omega0.models.diffusion import check_noise_scale, policy_noise_scale
from omega0.registry import lookup
from omega0.runtime.safety import CommandGuard, SafetyConfig

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExecutorConfig:
    horizon: int = 25  # H: actions predicted per update
    execute: int = 8  # K: actions executed before the next update
    prefix: int | None = None  # M: clean RTC prefix; None = measured delay in steps, in [1, max_prefix]
    max_prefix: int = 8
    overlap: int = 3  # O: actions blended at each boundary (the paper does not state O)
    fps: float = float(FPS)
    expected_delay: int | None = None  # d in steps before any measurement (async validation uses it)
    delay_window: int = 10  # the delay estimate is the max over this many recent updates
    deadline_s: float | None = None  # an inference slower than this is dropped; the chunk continues
    # The longest one act() blocks on inference (robot path); then it holds. None: wait forever.
    hang_timeout_s: float | None = 5.0
    # d in control steps, fixed (simulation); None = measured wall-clock latency (the real robot)
    simulated_delay: int | None = None
    steps: int | None = None  # denoising steps passed to sample_actions (None: the policy's default)
    # Sampling temperature: the DDIM start noise is N(0, noise_scale²). Below 1 trades the
    # chunk's sample variance for precision (0: deterministic, near the conditional mean).
    # None: the policy's own `sample_noise_scale` (its checkpoint's), else 1.
    noise_scale: float | None = None
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    def __post_init__(self) -> None:
        H, K = self.horizon, self.execute
        if H < 1:
            raise ValueError(f"ExecutorConfig.horizon must be >= 1, got {H}")
        if not 1 <= K <= H:
            raise ValueError(f"ExecutorConfig.execute must be in [1, horizon={H}], got {K}")
        if not 0 <= self.max_prefix <= H - K:
            raise ValueError(f"ExecutorConfig.max_prefix must be in [0, horizon - execute = {H - K}], got "
                             f"{self.max_prefix}")
        if self.prefix is not None and not 0 <= self.prefix <= self.max_prefix:
            raise ValueError(f"ExecutorConfig.prefix must be None or in [0, max_prefix={self.max_prefix}], got "
                             f"{self.prefix}")
        if not 0 <= self.overlap <= H - K:
            raise ValueError(f"ExecutorConfig.overlap must be in [0, horizon - execute = {H - K}], got {self.overlap}")
        if self.fps <= 0:
            raise ValueError(f"ExecutorConfig.fps must be positive, got {self.fps}")
        if self.expected_delay is not None and self.expected_delay < 0:
            raise ValueError(f"ExecutorConfig.expected_delay must be >= 0, got {self.expected_delay}")
        if self.delay_window < 1:
            raise ValueError(f"ExecutorConfig.delay_window must be >= 1, got {self.delay_window}")
        if self.deadline_s is not None and not self.deadline_s > 0:
            raise ValueError(f"ExecutorConfig.deadline_s must be positive or None, got {self.deadline_s}")
        if self.hang_timeout_s is not None and not 0 < self.hang_timeout_s < float("inf"):
            raise ValueError(f"ExecutorConfig.hang_timeout_s must be positive and finite or None, got "
                             f"{self.hang_timeout_s}")
        if self.noise_scale is not None:
            check_noise_scale(self.noise_scale, "ExecutorConfig.noise_scale")
        if self.simulated_delay is not None and self.simulated_delay < 0:
            raise ValueError(f"ExecutorConfig.simulated_delay must be None or >= 0, got {self.simulated_delay}")


# Named presets; the last four are the boundary-smoothness ablation of benchmarks/runtime.py.
EXECUTOR_PRESETS: dict[str, ExecutorConfig] = {
    "paper": ExecutorConfig(),
    "no_rtc_no_blend": ExecutorConfig(prefix=0, overlap=0),
    "blend_only": ExecutorConfig(prefix=0, overlap=3),
    "rtc_only": ExecutorConfig(prefix=None, overlap=0),
    "rtc_blend": ExecutorConfig(prefix=None, overlap=3),
}


def get_executor_config(name: str, **overrides: Any) -> ExecutorConfig:
    """A named preset, optionally with fields replaced."""
    return replace(lookup(EXECUTOR_PRESETS, name, "executor preset"), **overrides)


def check_async_timing(horizon: int, execute: int, delay: int) -> None:
    """Refuse asynchronous configurations that break d <= K <= H - d."""
    if not (delay <= execute <= horizon - delay):
        raise ValueError(
            f"asynchronous execution needs d <= K <= H - d (inference must finish before the next "
            f"update, and a chunk must last until the next one arrives); got d={delay} "
            f"(delay in control steps), K={execute} (execute), H={horizon} (horizon)"
        )


@dataclass
class UpdateRecord:
    """What happened at one policy update (for logs, tests and benchmarks)."""

    obs_step: int
    prefix_len: int
    latency_s: float = float("nan")
    arrival_step: int | None = None
    skipped: int = 0  # actions of the new chunk whose time had passed
    dropped: bool = False  # missed its deadline; the current chunk continued


@dataclass
class _Pending:
    obs_step: int
    prefix: np.ndarray | None
    launched: float
    future: concurrent.futures.Future | None = None
    result: tuple[np.ndarray, float] | None = None  # (chunk, finish time) when run inline
    record: UpdateRecord | None = None
    blocking: bool = False  # the caller waited for it (no chunk was running)


class RecedingHorizonExecutor:
    """Turns a chunked policy into one (66,) unnormalized command per control step.

    Synchronous: at every K-th step the call blocks on inference (at most `deadline_s`
    once a chunk is running; a late result is dropped and the current chunk continues).
    With `simulated_delay` set, d is that many steps whatever inference really takes.
    Any object with `sample_actions(observation, prefix=None, noise=None, steps=None)` and
    `norm_stats` works as policy (a local `Omega0Policy`, or `RemotePolicy` for a server); it
    gets the observation with the state normalized by `norm_stats.normalize_state` and returns
    normalized actions.
    """

    asynchronous = False

    def __init__(self, policy, config: ExecutorConfig | None = None, seed: int = 0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.policy = policy
        self.config = config or ExecutorConfig()
        self.seed = int(seed)
        self.clock = clock  # seconds, for the measured latency and the deadlines (tests pass a fake one)
        self.guard = CommandGuard(self.config.safety, policy.norm_stats)
        scale = self.config.noise_scale
        self.noise_scale = policy_noise_scale(policy, scale)
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None
        self._episode = -1
        self.task: str | None = None
        self._reset_state()

    # ------------------------------------------------------------------ public API
    def reset(self, task: str) -> None:
        """Start an episode: the instruction is fixed for its whole length."""
        self._drain()
        self._episode += 1
        self.task = task
        if hasattr(self.policy, "reset"):
            self.policy.reset()
        self._reset_state()

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        """The unnormalized (66,) command for this control step."""
        if self.task is None:
            raise RuntimeError("call reset(task) before act()")
        t = self.step
        self._poll(t)
        if self._pending is None and t >= self._next_update:
            self._launch(observation, t)
            self._wait(t)
        action = self._emit(t)
        self.step += 1
        return action

    @property
    def simulated(self) -> bool:
        """Latency is simulated (`simulated_delay`): no wall-clock time enters any decision."""
        return self.config.simulated_delay is not None

    @property
    def delay_estimate(self) -> int:
        """Control steps that pass during inference: `simulated_delay` when set, else the
        max over recent measured updates."""
        if self.simulated:
            return self.config.simulated_delay
        if self._delays:
            return max(self._delays)
        return self.config.expected_delay if self.config.expected_delay is not None else 0

    def prefix_length(self) -> int:
        cfg = self.config
        if cfg.prefix is not None:
            return cfg.prefix
        return min(cfg.max_prefix, max(1, self.delay_estimate)) if cfg.max_prefix else 0

    @property
    def plan(self) -> tuple[int, np.ndarray] | None:
        """(start step, normalized (H, 66) chunk after blending) currently executing."""
        return None if self._plan is None else (self._plan_start, self._plan.copy())

    def wait_for_inference(self, timeout: float | None = None) -> bool:
        """Block until a running inference finishes (True) or `timeout` passes (False); the
        result is still taken up by the next `act`, at that step."""
        p = self._pending
        if p is None or p.future is None:
            return True
        return bool(concurrent.futures.wait([p.future], timeout=timeout).done)

    def close(self) -> None:
        self._drain()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _reset_state(self) -> None:
        self.step = 0
        self.rng = np.random.default_rng([self.seed, max(self._episode, 0)])
        self.guard.reset()
        self.updates: list[UpdateRecord] = []
        self._plan: np.ndarray | None = None
        self._plan_start = 0
        self._next_update = 0
        self._pending: _Pending | None = None
        self._delays: collections.deque[int] = collections.deque(maxlen=self.config.delay_window)

    def _needs_worker(self) -> bool:
        if self.simulated:  # inline: the result is taken up at a step fixed by simulated_delay
            return False
        return self.asynchronous or self.config.deadline_s is not None or self.config.hang_timeout_s is not None

    def _latency_for_decisions(self, measured_s: float) -> float:
        """Seconds an inference counts as having taken (simulated, or the measured wall clock)."""
        return self.config.simulated_delay / self.config.fps if self.simulated else measured_s

    def _launch(self, observation: dict[str, Any], t: int) -> None:
        H = self.config.horizon
        M = self.prefix_length()
        prefix = None
        if M > 0 and self._plan is not None:
            k = t - self._plan_start
            M = max(0, min(M, H - k))  # only what the current plan still covers
            prefix = self._plan[k : k + M].copy() if M else None  # (M, 66) unexecuted, normalized
        noise = self.rng.standard_normal((1, H, ACTION_DIM)) * self.noise_scale  # (B=1, H, 66)
        noise = noise.astype(np.float32)
        record = UpdateRecord(obs_step=t, prefix_len=0 if prefix is None else len(prefix))
        self.updates.append(record)
        pending = _Pending(obs_step=t, prefix=prefix, launched=self.clock(), record=record)
        obs = self._policy_observation(observation)
        if self._needs_worker():
            if self._pool is None:
                self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="omega0-infer")
            pending.future = self._pool.submit(self._infer, obs, prefix, noise)
        else:
            pending.result = self._infer(obs, prefix, noise)
        self._pending = pending
        self._next_update = t + self.config.execute

    def _wait(self, t: int) -> None:
        p = self._pending
        if p is None:
            return
        covered = self._plan is not None and t - self._plan_start < self.config.horizon
        p.blocking = not covered
        if p.future is None:
            self._poll(t)
            return
        if self.asynchronous and covered:
            return  # the current chunk keeps running; the result is picked up when ready
        timeout = None
        elapsed = self.clock() - p.launched
        if covered and self.config.deadline_s is not None:
            timeout = max(0.0, self.config.deadline_s - elapsed)
        if self.config.hang_timeout_s is not None:
            timeout = max(0.0, min(self.config.hang_timeout_s - elapsed, float("inf") if timeout is None else timeout))
        concurrent.futures.wait([p.future], timeout=timeout)
        self._poll(t)

    def _poll(self, t: int) -> None:
        p = self._pending
        if p is None:
            return
        if p.future is not None:
            if not p.future.done():
                return
            result = p.future.result()  # re-raises an inference error here, with its traceback
        else:
            if (self.asynchronous and self.simulated and not p.blocking
                    and t - p.obs_step < self.config.simulated_delay):
                return  # computed already, but in simulated time it arrives at obs_step + d
            result = p.result
        self._pending = None
        chunk, finished = result
        rec = p.record
        rec.latency_s = finished - p.launched
        rec.arrival_step = t
        d = t - p.obs_step  # control steps that passed during inference
        if self.simulated:
            self._delays.append(self.config.simulated_delay)
        elif not self.asynchronous:  # the robot waited: the steps that WOULD pass during inference
            self._delays.append(math.ceil(rec.latency_s * self.config.fps - 1e-9))
        elif not p.blocking:  # a start-up wait says nothing about the delay while running
            self._delays.append(d)
        if self.asynchronous and d > self.config.execute:
            logger.warning("update at step %d: delay of %d steps exceeds execute K=%d; updates fall behind",
                           p.obs_step, d, self.config.execute)
        latency_s = self._latency_for_decisions(rec.latency_s)
        late = self.config.deadline_s is not None and latency_s > self.config.deadline_s
        running = self._plan is not None and 0 <= t - self._plan_start < self.config.horizon
        if (late and running) or d >= self.config.horizon:  # late with nothing to continue: still used
            rec.dropped = True
            logger.warning(
                "update at step %d: inference took %.1f ms%s (%d steps), past its deadline; "
                "the current chunk continues", p.obs_step, 1e3 * latency_s,
                " (simulated)" if self.simulated else "", d,
            )
            self._next_update = min(self._next_update, t)  # replan from a fresh observation now
            return
        self._integrate(chunk, p, d)

    def _integrate(self, chunk: np.ndarray, p: _Pending, d: int) -> None:
        cfg = self.config
        new = chunk.copy()
        M = 0 if p.prefix is None else len(p.prefix)
        if M:
            new[:M] = p.prefix  # the clean prefix is kept exactly, whatever the policy returned
        if self._plan is not None and cfg.overlap:
            b0 = max(d, M)  # first action of the new chunk that is executed and not pinned by the prefix
            for j in range(cfg.overlap):
                idx = b0 + j
                k = p.obs_step + idx - self._plan_start  # same control step in the old plan
                if idx >= cfg.horizon or not 0 <= k < cfg.horizon:
                    break
                alpha = (j + 1) / (cfg.overlap + 1)
                new[idx] = (1.0 - alpha) * self._plan[k] + alpha * new[idx]
        p.record.skipped = d
        self._plan = new
        self._plan_start = p.obs_step

    def _emit(self, t: int) -> np.ndarray:
        if self._plan is None or not 0 <= t - self._plan_start < self.config.horizon:
            p = self._pending
            reason = "no chunk covers this step (inference late)"
            if p is not None and p.future is not None and not p.future.done():
                running = self.clock() - p.launched
                reason = (f"no chunk covers this step: inference has been running {running:.1f} s "
                          f"(hang_timeout_s={self.config.hang_timeout_s})")
            return self.guard.hold(t, reason, invalid=False)
        return self.guard.filter(self._plan[t - self._plan_start], t)

    def _infer(self, obs: dict[str, Any], prefix: np.ndarray | None, noise: np.ndarray) -> tuple[np.ndarray, float]:
        import torch  # lazy: torch only where tensors are needed

        kwargs: dict[str, Any] = {"noise": torch.from_numpy(noise)}
        if prefix is not None:
            kwargs["prefix"] = torch.from_numpy(prefix[None])  # (B=1, M, 66)
        if self.config.steps is not None:
            kwargs["steps"] = self.config.steps
        with torch.inference_mode():
            out = self.policy.sample_actions(obs, **kwargs)
        if hasattr(out, "detach"):
            out = out.detach().to("cpu", torch.float32).numpy()
        out = np.asarray(out, dtype=np.float32)
        H = self.config.horizon
        if out.shape == (H, ACTION_DIM):
            out = out[None]
        if out.shape != (1, H, ACTION_DIM):
            raise ValueError(f"policy.sample_actions returned shape {out.shape}, expected (1, {H}, {ACTION_DIM})")
        return out[0], self.clock()

    def _policy_observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        """The observation as the policy takes it: a batch dim of 1, the images the policy reads
        (`policy.image_keys`, where it has one; else all) as given (uint8), the state NORMALIZED
        with `policy.norm_stats` (float32; the one place it is normalized)."""
        import torch  # lazy: torch only where tensors are needed

        if STATE not in observation:
            raise KeyError(f"observation has no {STATE!r} (keys: {sorted(observation)})")
        reads = getattr(self.policy, "image_keys", None)  # views the policy reads; others are not copied
        skip = set(VIEW_KEYS).difference(reads(self.task)) if reads is not None else set()
        out: dict[str, Any] = {}
        for key in observation:
            if key == TASK or key in skip:
                continue
            value = observation[key]
            if isinstance(value, np.ndarray):
                out[key] = torch.from_numpy(np.array(value)[None])  # (1, ...) own writable copy
            elif hasattr(value, "unsqueeze"):
                out[key] = value.unsqueeze(0)
        state = out[STATE].float() if STATE in out else torch.as_tensor(np.asarray(observation[STATE]))[None].float()
        out[STATE] = torch.as_tensor(self.policy.norm_stats.normalize_state(state)).float()  # (1, S)
        out[TASK] = [self.task]
        return out

    def _drain(self) -> None:
        p, self._pending = getattr(self, "_pending", None), None
        if p is not None and p.future is not None:
            done = concurrent.futures.wait([p.future], timeout=self.config.hang_timeout_s).done
            if not done:  # a hung inference: abandon its thread rather than hang reset()/close() too
                logger.warning("an inference still running after %s s is abandoned", self.config.hang_timeout_s)
                if self._pool is not None:
                    self._pool.shutdown(wait=False)
                    self._pool = None


class AsyncExecutor(RecedingHorizonExecutor):
    """Inference runs in a background thread while the current chunk executes.

    The delay d is measured in control steps (steps between an update's observation and
    the step its result is first used) and tracked over recent updates; it sets the
    automatic prefix. Actions of a new chunk whose time has passed are skipped. The
    configuration is checked against d <= K <= H - d with d = `simulated_delay`, else
    `expected_delay` (or `max_prefix` when both are unset), and refused with a clear error
    otherwise. With `simulated_delay` inference runs inline and its result is used from
    exactly d steps after its observation (the simulated clock, not the wall clock).
    """

    asynchronous = True

    def __init__(self, policy, config: ExecutorConfig | None = None, seed: int = 0,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        config = config or ExecutorConfig()
        d = next(v for v in (config.simulated_delay, config.expected_delay, config.max_prefix) if v is not None)
        check_async_timing(config.horizon, config.execute, d)
        super().__init__(policy, config, seed, clock)
