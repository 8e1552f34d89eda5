"""The last check before a command leaves the runtime.

A command is withheld (the guard holds the last valid one, logs why, and counts it) when it

    is NaN/inf, before or after denormalization,
    has a latent beyond the latent limit   |z_d| > limit_d              (normalized units),
    jumps too far from the last sent one   |z_d - z_prev_d| > jump_d    (one control step).

The limits come from the policy's own norm stats: the data's normalized extreme per latent
dim (max of |min_d|, |max_d| after normalization) times `latent_margin`, at least
`latent_floor`; the jump limit is `jump_margin` times the data's normalized range per dim.
Stats without min/max (a stand-in) get the fixed `FALLBACK_LATENT_LIMIT` for both. A fixed
`latent_limit` / `jump_limit` overrides either.

It raises `SafetyStop` when
    the `max_invalid`-th command of an episode was invalid,
    a command was held more than `max_hold_steps` steps in a row (inference late or failing),
    a held command is older than `max_stale_s` seconds (wall clock; off unless set, so that
        a simulated rollout never depends on the machine's speed).

Hand commands are clipped to [0, 1] (and the first clip of an episode, then every 100th, is
logged with the values).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from omega0.embodiment import ACTION_DIM, LATENT_DIM

logger = logging.getLogger(__name__)

FALLBACK_LATENT_LIMIT = 10.0  # stds; used when the norm stats carry no min/max to derive limits from
CLIP_LOG_EVERY = 100


class SafetyStop(RuntimeError):
    """Raised when the runtime must stop sending commands (too many invalid ones)."""


def _positive(name: str, value, allow_none: bool = True) -> None:
    if value is None and allow_none:
        return
    if not (isinstance(value, (int, float)) and value > 0 and np.isfinite(value)):
        raise ValueError(f"SafetyConfig.{name} must be a positive finite number{' or None' if allow_none else ''}, "
                         f"got {value!r}")


@dataclass(frozen=True)
class SafetyConfig:
    # |normalized latent| limit in stds; None: latent_margin x the data's extreme per dim (>= latent_floor)
    latent_limit: float | None = None
    latent_margin: float = 1.5
    latent_floor: float = 6.0
    # |one-step change of the normalized latent| limit; None: jump_margin x the data's range per dim
    jump_limit: float | None = None
    jump_margin: float = 1.5
    max_invalid: int = 10  # the max_invalid-th invalid command of an episode raises SafetyStop
    max_hold_steps: int = 30  # more consecutive held commands than this raise SafetyStop
    max_stale_s: float | None = None  # a held command older than this (wall clock) raises SafetyStop

    def __post_init__(self) -> None:
        for name in ("latent_limit", "jump_limit", "max_stale_s"):
            _positive(name, getattr(self, name))
        for name in ("latent_margin", "latent_floor", "jump_margin"):
            _positive(name, getattr(self, name), allow_none=False)
        if self.max_invalid < 1:
            raise ValueError(f"SafetyConfig.max_invalid must be >= 1, got {self.max_invalid}")
        if self.max_hold_steps < 0:
            raise ValueError(f"SafetyConfig.max_hold_steps must be >= 0, got {self.max_hold_steps}")


def data_extremes(norm_stats) -> tuple[np.ndarray, np.ndarray] | None:
    """(extreme |z|, range of z) per latent dim of the data behind `norm_stats`, in normalized
    units, or None when the stats carry no action min/max (then fixed limits apply)."""
    action = getattr(norm_stats, "action", None)
    lo, hi = getattr(action, "min", None), getattr(action, "max", None)
    if lo is None or hi is None:
        return None
    z_lo = np.asarray(norm_stats.normalize_action(np.asarray(lo, np.float64)), np.float64)[:LATENT_DIM]
    z_hi = np.asarray(norm_stats.normalize_action(np.asarray(hi, np.float64)), np.float64)[:LATENT_DIM]
    return np.maximum(np.abs(z_lo), np.abs(z_hi)), np.abs(z_hi - z_lo)


class CommandGuard:
    """Validates one action per control step; keeps the last valid one to hold."""

    def __init__(self, config: SafetyConfig, norm_stats) -> None:
        self.config = config
        self.norm_stats = norm_stats
        self.latent_limit, self.jump_limit = self._limits(config, norm_stats)
        self.reset()

    @staticmethod
    def _limits(cfg: SafetyConfig, norm_stats) -> tuple[np.ndarray, np.ndarray]:
        """Per-latent-dim limits (64,) on |z| and on |z - z_prev|."""
        data = data_extremes(norm_stats)
        if data is None:
            logger.info("norm stats carry no action min/max: fixed latent and jump limits of %g stds",
                        FALLBACK_LATENT_LIMIT)
            extreme_limit = np.full(LATENT_DIM, FALLBACK_LATENT_LIMIT)
            jump = np.full(LATENT_DIM, FALLBACK_LATENT_LIMIT)
        else:
            extreme, span = data
            extreme_limit = np.maximum(cfg.latent_margin * extreme, cfg.latent_floor)
            jump = np.maximum(cfg.jump_margin * span, cfg.latent_floor)
        latent = np.full(LATENT_DIM, cfg.latent_limit) if cfg.latent_limit is not None else extreme_limit
        if cfg.jump_limit is not None:
            jump = np.full(LATENT_DIM, cfg.jump_limit)
        return latent.astype(np.float64), jump.astype(np.float64)

    def reset(self) -> None:
        self.last_valid: np.ndarray | None = None
        self.last_sent_latent: np.ndarray | None = None  # normalized latent of the last valid command
        self.invalid_count = 0
        self.held_steps = 0
        self.held_in_a_row = 0
        self.clipped_steps = 0
        self._valid_at: float | None = None  # wall-clock time the last valid command passed

    def problem(self, normalized: np.ndarray) -> str | None:
        """Why this normalized action must not be sent, or None when it is fine."""
        if normalized.shape != (ACTION_DIM,):
            return f"action has shape {normalized.shape}, expected ({ACTION_DIM},)"
        if not np.all(np.isfinite(normalized)):
            bad = np.flatnonzero(~np.isfinite(normalized))
            return f"non-finite values at action dims {bad[:8].tolist()}"
        latent = normalized[:LATENT_DIM].astype(np.float64)
        excess = np.abs(latent) / self.latent_limit
        d = int(np.argmax(excess))
        if excess[d] > 1.0:
            return (f"latent out of range: |normalized latent| {abs(latent[d]):.3g} at dim {d} > limit "
                    f"{self.latent_limit[d]:.3g}")
        if self.last_sent_latent is not None:
            jump = np.abs(latent - self.last_sent_latent) / self.jump_limit
            d = int(np.argmax(jump))
            if jump[d] > 1.0:
                return (f"latent jump too large: {self.last_sent_latent[d]:.3g} -> {latent[d]:.3g} at dim {d} "
                        f"in one step > limit {self.jump_limit[d]:.3g}")
        return None

    def filter(self, normalized: np.ndarray, step: int) -> np.ndarray:
        """Return the UNNORMALIZED command to send for `normalized` (denormalized once, here)."""
        normalized = np.asarray(normalized, dtype=np.float32)
        reason = self.problem(normalized)
        command = None
        if reason is None:
            command = np.asarray(self.norm_stats.unnormalize_action(normalized), dtype=np.float32)
            if not np.all(np.isfinite(command)):
                reason = "denormalized action is not finite"
        if reason is not None:
            return self.hold(step, reason)
        command = command.copy()
        hands = command[LATENT_DIM:]
        clipped = np.clip(hands, 0.0, 1.0)
        if np.any(clipped != hands):
            self.clipped_steps += 1
            if self.clipped_steps % CLIP_LOG_EVERY == 1:
                logger.warning("step %d: hand commands %s clipped to [0, 1] (%d clipped steps this episode)",
                               step, np.round(hands, 4).tolist(), self.clipped_steps)
        command[LATENT_DIM:] = clipped
        self.last_valid = command
        self.last_sent_latent = normalized[:LATENT_DIM].astype(np.float64)
        self.held_in_a_row = 0
        self._valid_at = time.monotonic()
        return command.copy()

    def hold(self, step: int, reason: str, invalid: bool = True) -> np.ndarray:
        """Repeat the last valid command (counting an invalid one towards the stop); a hold
        longer than `max_hold_steps` steps or older than `max_stale_s` seconds stops."""
        cfg = self.config
        if invalid:
            self.invalid_count += 1
            logger.warning(
                "step %d: command withheld (%s); holding the last valid command [%d/%d invalid]",
                step, reason, self.invalid_count, cfg.max_invalid,
            )
            if self.invalid_count >= cfg.max_invalid:
                raise SafetyStop(
                    f"step {step}: {self.invalid_count} invalid commands this episode "
                    f"(max_invalid={cfg.max_invalid}); last problem: {reason}"
                )
        else:
            logger.info("step %d: holding the last valid command (%s)", step, reason)
        if self.last_valid is None:
            raise SafetyStop(f"step {step}: no valid command has been produced yet to hold ({reason})")
        self.held_in_a_row += 1
        if self.held_in_a_row > cfg.max_hold_steps:
            raise SafetyStop(f"step {step}: the last valid command was held {self.held_in_a_row} steps in a row "
                             f"(max_hold_steps={cfg.max_hold_steps}); last reason: {reason}")
        if cfg.max_stale_s is not None and self._valid_at is not None:
            age = time.monotonic() - self._valid_at
            if age > cfg.max_stale_s:
                raise SafetyStop(f"step {step}: the held command is {age:.2f} s old "
                                 f"(max_stale_s={cfg.max_stale_s}); last reason: {reason}")
        self.held_steps += 1
        return self.last_valid.copy()
