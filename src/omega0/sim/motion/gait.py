"""A stepping gait for the kinematically carried G1 base.

The World integrates the base pose from the commanded planar velocity and yaw rate; this
generator gives the legs a stepping pattern consistent with that motion: a stance foot stays
fixed on the floor (in the world) while the swing foot lifts and lands ahead of where the
pelvis will be, alternating feet, plus a small lateral pelvis sway toward the stance foot.
Walking forward, sideways and turning in place all come from the same rule (a landing pose
placed at the nominal offset from the predicted pelvis pose at touchdown, half a step ahead).

Simplification (stated): there is no balance — the sway is cosmetic, and the base follows
its velocity command exactly whatever the feet do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DT = 1.0 / 30.0


@dataclass(frozen=True)
class GaitConfig:
    step_frames: int = 12  # frames per single step (0.4 s at 30 Hz)
    step_height: float = 0.05  # m, swing-foot apex
    stance_width: float = 0.119  # m, |y| of each foot site from the pelvis
    foot_x: float = 0.0  # m, foot site x in the pelvis heading frame
    sway: float = 0.015  # m, lateral pelvis sway toward the stance foot
    start_speed: float = 0.02  # m/s: slower commands with feet at home mean "stand"
    start_yaw_rate: float = 0.05  # rad/s
    home_tolerance: float = 0.015  # m / rad: feet this close to home need no step

    def __post_init__(self) -> None:
        if self.step_frames < 4:
            raise ValueError(f"GaitConfig.step_frames must be >= 4, got {self.step_frames}")
        if not 0.0 <= self.step_height < 0.2:
            raise ValueError(f"GaitConfig.step_height must be in [0, 0.2), got {self.step_height}")


def wrap_angle(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def _home(base: np.ndarray, side: str, cfg: GaitConfig) -> np.ndarray:
    """World foot pose (x, y, yaw) at the nominal offset from a base pose (x, y, yaw)."""
    sgn = 1.0 if side == "left" else -1.0
    c, s = np.cos(base[2]), np.sin(base[2])
    return np.array([base[0] + c * cfg.foot_x - s * sgn * cfg.stance_width,
                     base[1] + s * cfg.foot_x + c * sgn * cfg.stance_width, base[2]])


def min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class GaitGenerator:
    """Per-frame foot poses for a base trajectory; call :meth:`tick` once per 30 Hz frame."""

    def __init__(self, base_pose: np.ndarray, config: GaitConfig | None = None):
        self.config = config or GaitConfig()
        base = np.asarray(base_pose, dtype=np.float64)[:3]
        self.feet = {side: _home(base, side, self.config) for side in ("left", "right")}
        self.swing: str | None = None  # foot in the air
        self.next_swing = "left"
        self.frame = 0  # frames into the current step
        self.start = np.zeros(3)
        self.land = np.zeros(3)
        self.steps_taken = 0

    @property
    def walking(self) -> bool:
        return self.swing is not None

    def sway_velocity(self) -> float:
        """Lateral pelvis velocity (heading frame) of the sway at the current frame."""
        if self.swing is None:
            return 0.0
        cfg = self.config
        sgn = -1.0 if self.swing == "left" else 1.0  # sway toward the stance foot
        t = self.frame / cfg.step_frames
        return sgn * cfg.sway * np.pi / (cfg.step_frames * DT) * np.cos(np.pi * t)

    def _needs_step(self, base: np.ndarray, vel_world: np.ndarray, yaw_rate: float) -> bool:
        cfg = self.config
        if np.hypot(*vel_world) > cfg.start_speed or abs(yaw_rate) > cfg.start_yaw_rate:
            return True
        for side in ("left", "right"):
            h = _home(base, side, cfg)
            if np.hypot(*(self.feet[side][:2] - h[:2])) > cfg.home_tolerance or \
                    abs(wrap_angle(self.feet[side][2] - h[2])) > 2 * cfg.home_tolerance:
                return True
        return False

    def _landing(self, side: str, base: np.ndarray, vel_world: np.ndarray, yaw_rate: float) -> np.ndarray:
        """Nominal offset from the pelvis pose predicted half a step past touchdown."""
        t = 1.5 * self.config.step_frames * DT
        pred = np.array([base[0] + vel_world[0] * t, base[1] + vel_world[1] * t, base[2] + yaw_rate * t])
        return _home(pred, side, self.config)

    def tick(self, base_pose: np.ndarray, vel_world: np.ndarray, yaw_rate: float) -> dict[str, np.ndarray]:
        """Advance one frame; base_pose (x, y, yaw) is the pelvis pose at this frame.

        Returns {side: (x, y, z_lift, yaw)} world foot poses (z_lift above the stance height).
        """
        cfg = self.config
        base = np.asarray(base_pose, dtype=np.float64)[:3]
        vel_world = np.asarray(vel_world, dtype=np.float64)[:2]
        if self.swing is None and self._needs_step(base, vel_world, yaw_rate):
            self._begin(self.next_swing, base, vel_world, yaw_rate)
        out = {side: np.array([*self.feet[side][:2], 0.0, self.feet[side][2]]) for side in ("left", "right")}
        if self.swing is not None:
            self.frame += 1
            s = self.frame / cfg.step_frames
            # Re-aim the landing as the base command changes (the foot is still in the air).
            self.land = self._landing(self.swing, base, vel_world, yaw_rate) if s < 0.7 else self.land
            a = min_jerk(s)
            xy = (1 - a) * self.start[:2] + a * self.land[:2]
            yaw = self.start[2] + a * wrap_angle(self.land[2] - self.start[2])
            out[self.swing] = np.array([xy[0], xy[1], cfg.step_height * np.sin(np.pi * min(s, 1.0)), yaw])
            if self.frame >= cfg.step_frames:
                self.feet[self.swing] = np.array([xy[0], xy[1], yaw])
                out[self.swing][2] = 0.0
                self.next_swing = "right" if self.swing == "left" else "left"
                self.swing = None
                self.steps_taken += 1
        return out

    def _begin(self, side: str, base: np.ndarray, vel_world: np.ndarray, yaw_rate: float) -> None:
        self.swing = side
        self.frame = 0
        self.start = self.feet[side].copy()
        self.land = self._landing(side, base, vel_world, yaw_rate)
