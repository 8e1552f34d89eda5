"""The last check before a command leaves the runtime.

A NaN, inf or out-of-range latent is never sent: the guard holds the last valid command,
logs why, and raises `SafetyStop` once `max_invalid` commands of an episode were invalid.
Hand commands are clipped to [0, 1]. The range check is done on the NORMALIZED latent
(mean–std units), where "out of range" has the same meaning for every dataset.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from omega0.embodiment import ACTION_DIM, LATENT_DIM

logger = logging.getLogger(__name__)


class SafetyStop(RuntimeError):
    """Raised when the runtime must stop sending commands (too many invalid ones)."""


@dataclass(frozen=True)
class SafetyConfig:
    latent_limit: float = 10.0  # |normalized latent| above this many stds is out of range
    max_invalid: int = 10  # the max_invalid-th invalid command of an episode raises SafetyStop

    def __post_init__(self) -> None:
        if not (self.latent_limit > 0 and np.isfinite(self.latent_limit)):
            raise ValueError(f"SafetyConfig.latent_limit must be a positive finite number, got {self.latent_limit}")
        if self.max_invalid < 1:
            raise ValueError(f"SafetyConfig.max_invalid must be >= 1, got {self.max_invalid}")


class CommandGuard:
    """Validates one action per control step; keeps the last valid one to hold."""

    def __init__(self, config: SafetyConfig, norm_stats) -> None:
        self.config = config
        self.norm_stats = norm_stats
        self.reset()

    def reset(self) -> None:
        self.last_valid: np.ndarray | None = None
        self.invalid_count = 0
        self.held_steps = 0

    def problem(self, normalized: np.ndarray) -> str | None:
        """Why this normalized action must not be sent, or None when it is fine."""
        if normalized.shape != (ACTION_DIM,):
            return f"action has shape {normalized.shape}, expected ({ACTION_DIM},)"
        if not np.all(np.isfinite(normalized)):
            bad = np.flatnonzero(~np.isfinite(normalized))
            return f"non-finite values at action dims {bad[:8].tolist()}"
        peak = float(np.max(np.abs(normalized[:LATENT_DIM])))
        if peak > self.config.latent_limit:
            return f"latent out of range: max |normalized latent| {peak:.3g} > limit {self.config.latent_limit}"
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
        command[LATENT_DIM:] = np.clip(command[LATENT_DIM:], 0.0, 1.0)
        self.last_valid = command
        return command.copy()

    def hold(self, step: int, reason: str, invalid: bool = True) -> np.ndarray:
        """Repeat the last valid command (counting an invalid one towards the stop)."""
        if invalid:
            self.invalid_count += 1
            logger.warning(
                "step %d: command withheld (%s); holding the last valid command [%d/%d invalid]",
                step, reason, self.invalid_count, self.config.max_invalid,
            )
            if self.invalid_count >= self.config.max_invalid:
                raise SafetyStop(
                    f"step {step}: {self.invalid_count} invalid commands this episode "
                    f"(max_invalid={self.config.max_invalid}); last problem: {reason}"
                )
        else:
            logger.info("step %d: holding the last valid command (%s)", step, reason)
        if self.last_valid is None:
            raise SafetyStop(f"step {step}: no valid command has been produced yet to hold ({reason})")
        self.held_steps += 1
        return self.last_valid.copy()
