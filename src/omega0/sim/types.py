"""Value types shared by the simulator's parts (world, tasks, experts, motion codec)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omega0.embodiment import G1_BODY_JOINTS, HAND_COMMAND_DIM

NUM_BODY_JOINTS = len(G1_BODY_JOINTS)  # 29
BASE_DIM = 4  # vx, vy, yaw_rate, height
MOTION_DIM = NUM_BODY_JOINTS + BASE_DIM  # 33: one reference-motion frame (no hands)
TARGET_DIM = MOTION_DIM + HAND_COMMAND_DIM  # 35


@dataclass(frozen=True)
class WholeBodyTarget:
    """One 30 Hz whole-body command: what SONIC would be asked to track.

    joints: (29,) body joint targets in ``g1_dex3`` embodiment order (radians).
    base_velocity: (2,) planar base velocity in the heading (yaw) frame, m/s.
    yaw_rate: rad/s. base_height: pelvis height above the floor, m.
    hand: (2,) left/right hand commands in [0, 1] (1 = closed).
    Vector layout (35): [joints 29, vx, vy, yaw_rate, height, hand_l, hand_r]; the first 33 are
    one frame of reference motion.
    """

    joints: np.ndarray
    base_velocity: np.ndarray
    yaw_rate: float
    base_height: float
    hand: np.ndarray

    def __post_init__(self) -> None:
        j = np.asarray(self.joints, dtype=np.float64)
        v = np.asarray(self.base_velocity, dtype=np.float64)
        h = np.asarray(self.hand, dtype=np.float64)
        if j.shape != (NUM_BODY_JOINTS,):
            raise ValueError(f"WholeBodyTarget.joints must have shape ({NUM_BODY_JOINTS},), got {j.shape}")
        if v.shape != (2,):
            raise ValueError(f"WholeBodyTarget.base_velocity must have shape (2,), got {v.shape}")
        if h.shape != (HAND_COMMAND_DIM,):
            raise ValueError(f"WholeBodyTarget.hand must have shape ({HAND_COMMAND_DIM},), got {h.shape}")
        scalars = np.array([self.yaw_rate, self.base_height], dtype=np.float64)
        for name, arr in (("joints", j), ("base_velocity", v), ("hand", h), ("yaw_rate/base_height", scalars)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"WholeBodyTarget.{name} is not finite: {arr}")
        # Frozen: store defensive read-only copies (validation, not mutation of the caller's arrays).
        for name, arr in (("joints", j), ("base_velocity", v), ("hand", h)):
            arr = arr.copy()
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "yaw_rate", float(self.yaw_rate))
        object.__setattr__(self, "base_height", float(self.base_height))

    def to_vector(self) -> np.ndarray:
        """(35,) float32 [joints 29, vx, vy, yaw_rate, height, hand_l, hand_r]."""
        return np.concatenate(
            [self.joints, self.base_velocity, [self.yaw_rate, self.base_height], self.hand]
        ).astype(np.float32)

    def motion_vector(self) -> np.ndarray:
        """(33,) float32: the reference-motion frame without hands."""
        return self.to_vector()[:MOTION_DIM]

    @classmethod
    def from_vector(cls, vec: np.ndarray, hand: np.ndarray | None = None) -> WholeBodyTarget:
        """From 35 floats, or from 33 (motion frame) plus ``hand`` (default open)."""
        vec = np.asarray(vec, dtype=np.float64).reshape(-1)
        if vec.shape[0] == MOTION_DIM:
            hand = np.zeros(HAND_COMMAND_DIM) if hand is None else np.asarray(hand, dtype=np.float64)
        elif vec.shape[0] == TARGET_DIM:
            if hand is not None:
                raise ValueError("WholeBodyTarget.from_vector: hand given twice (35-D vector and hand=)")
            hand = vec[MOTION_DIM:]
        else:
            raise ValueError(f"WholeBodyTarget.from_vector needs {TARGET_DIM} or {MOTION_DIM} floats, got "
                             f"{vec.shape[0]}")
        n = NUM_BODY_JOINTS
        return cls(vec[:n], vec[n : n + 2], float(vec[n + 2]), float(vec[n + 3]), hand)

    def replace(self, **changes) -> WholeBodyTarget:
        fields = dict(
            joints=self.joints, base_velocity=self.base_velocity, yaw_rate=self.yaw_rate,
            base_height=self.base_height, hand=self.hand,
        )
        fields.update(changes)
        return WholeBodyTarget(**fields)
