"""Human motion replayed through the simulator's controller, filtered, recorded (Stage 2's data).

As the paper replays public human motion through SONIC and discards what SONIC cannot track:

    raw motions ─► canonicalize (omega0.data.human_motion) ─► retarget to the G1 (omega0.sim.retarget)
      ─► windows of `window_s` ─► each window, in an empty room, from its first retargeted pose:
             reference window (W=10 frames) + proprio ─► codec encoder ─► latent 64
             ─► (default) the decoder inverted from it: the grid latent whose decoded next
                frame is nearest the reference (MotionCodec.invert_numpy)
             latent + proprio ─► codec decoder ─► World (the `omega0 sim collect` path)
      ─► tracking error vs the reference: joint RMS (rad), base drift (m), pelvis height (m)
      ─► kept windows recorded as ω-HOME episodes (state 49, action [latent 64, hand 2],
         ego/exo RGB, exo depth), the rest counted by reason

Frame t holds the observation before action t (as in `omega0 sim collect`). Hand commands are
0 (open) throughout: the sources have no finger motion that maps to the Dex3 hands. The base
drift compares the robot's planar path with the retargeted one, both expressed from the
window's start pose. A window is discarded for the first failed check in this order:
`keypoint_error` (the retargeting itself missed the human by more than `max_keypoint_error`
on average), `joint_error`, `base_drift`, `height` (e.g. a foot on a box: the World keeps the
lowest foot on the floor, see omega0.sim.world).

The inversion is the default because the simulator's codec, unlike SONIC, was not trained on human
motion: its encoder misses human poses (an OMOMO window through the encoder's latent misses its
reference by 0.17 rad RMS, tracked raw by 0.004), so the filter would measure the encoder's
coverage rather than what the controller can execute.
`latent_source="encode"` keeps the encoder's latent (SONIC's path).

Each window is replayed first without rendering (the filter), then, if kept, once more with
rendering to record it; both runs are deterministic and must agree.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omega0.data import DatasetWriter
from omega0.data.human_motion import HumanMotion, RawMotion, canonicalize, source_instruction
from omega0.data.keys import ACTION, FPS, STATE, VIEW_KEYS
from omega0.data.video import VIDEO_PRESETS
from omega0.fileio import atomic_write_json
from omega0.sim.controller import LATENT_SOURCES, MotionCodec
from omega0.sim.env import EnvConfig, HouseholdEnv
from omega0.sim.retarget import Retargeter
from omega0.sim.world import WorldConfig

logger = logging.getLogger(__name__)

EMBODIMENT = "g1_dex3"
REPORT_FILE = "meta/human_replay.json"
REASONS = ("keypoint_error", "joint_error", "base_drift", "height")


@dataclass(frozen=True)
class ReplayConfig:
    """Windowing, the filter's thresholds and the recording of `omega0 human replay`."""

    window_s: float = 4.0
    min_window_s: float = 2.0  # a shorter tail of a sequence is not replayed
    max_keypoint_error: float = 0.08  # m, mean over the window's frames and keypoints
    max_joint_error: float = 0.15  # rad, RMS over the window's steps and 29 joints
    max_base_drift: float = 0.25  # m, largest planar distance from the reference path
    max_height_error: float = 0.08  # m, largest pelvis height difference
    image_size: tuple[int, int] = (96, 96)
    controller_dir: str | None = None
    latent_source: str = "invert"  # "invert": the decoder inverted from the encoder's latent; "encode": the encoder
    progress: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.min_window_s <= self.window_s:
            raise ValueError(f"human replay: need 0 < min_window_s <= window_s, got {self.min_window_s}, "
                             f"{self.window_s}")

        if self.latent_source not in LATENT_SOURCES:
            raise ValueError(f"human replay: latent_source must be one of {LATENT_SOURCES}, got {self.latent_source!r}")
        for name in ("max_keypoint_error", "max_joint_error", "max_base_drift", "max_height_error"):
            if not getattr(self, name) > 0:
                raise ValueError(f"human replay: {name} must be > 0, got {getattr(self, name)}")


# ------------------------------------------------------------------------- the empty room
@dataclass
class _RoomLayout:
    robot_start: tuple[float, float, float]
    robot_joints: np.ndarray
    task: str = "human_motion"


@dataclass
class EmptyRoom:
    """A task-shaped empty room (no stages) whose robot starts in a given pose."""

    start_joints: np.ndarray
    text: str
    name: str = "human_motion"
    stages: tuple[str, ...] = ()
    time_limit_s: float = 3600.0

    def build(self, spec, rng) -> _RoomLayout:
        return _RoomLayout((0.0, 0.0, 0.0), np.asarray(self.start_joints, dtype=np.float64))

    def instruction(self, layout) -> str:
        return self.text

    def check(self, world, layout) -> list[bool]:
        return []


# ------------------------------------------------------------------------------ one window
@dataclass
class WindowResult:
    """One replayed window: its errors, and what a recording keeps (arrays per step)."""

    sequence: str
    start: int  # first frame in the retargeted sequence
    frames: int
    keypoint_error: float  # m
    joint_rms: float  # rad
    base_drift: float  # m
    height_error: float  # m
    reason: str | None = None  # why it was discarded (the first failed check); None = kept
    failed: list[str] = field(default_factory=list)  # every failed check
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    images: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def kept(self) -> bool:
        return self.reason is None

    def summary(self) -> dict:
        return {"sequence": self.sequence, "start": self.start, "frames": self.frames,
                "keypoint_error_cm": round(100 * self.keypoint_error, 2), "joint_rms_rad": round(self.joint_rms, 4),
                "base_drift_m": round(self.base_drift, 4), "height_error_m": round(self.height_error, 4),
                "kept": self.kept, "reason": self.reason, "failed": self.failed}


def window_frames(reference: np.ndarray, t: int, window: int) -> np.ndarray:
    """(W, 33) frames t+1 .. t+W of a (T, 33) reference; past the end, the last pose held still."""
    idx = np.arange(t + 1, t + 1 + window)
    out = reference[np.minimum(idx, len(reference) - 1)].copy()
    out[idx >= len(reference), 29:32] = 0.0  # vx, vy, yaw rate
    return out


def replay_window(reference: np.ndarray, base: np.ndarray, codec, text: str, render: bool,
                  image_size: tuple[int, int] = (96, 96), latent_source: str = "invert") -> dict:
    """Drive the codec through one window of reference frames (T, 33) from frame 0's pose.

    base: (T, 4) the retargeted x, y, yaw, z. Each step's latent is the encoder's, or with
    latent_source="invert" the decoder's inversion from it (MotionCodec.invert_numpy).
    Returns the recorded arrays and the errors.
    """
    T = len(reference)
    env = HouseholdEnv(task=EmptyRoom(reference[0, :29].astype(np.float64), text), codec=codec, render=render,
                       config=EnvConfig(world=WorldConfig(render_size=tuple(image_size))))
    try:
        obs = env.reset(seed=0)
        W = codec.config.window
        c, s = np.cos(base[0, 2]), np.sin(base[0, 2])
        rel = base[:, :2] - base[0, :2]
        ref_xy = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)  # start frame
        states, actions = [], []
        frames = {k: [] for k in (VIEW_KEYS if render else ())}
        jerr, drift, herr = [], [], []
        hand = np.zeros(2, dtype=np.float32)
        for t in range(T - 1):
            states.append(np.asarray(obs[STATE], dtype=np.float32))
            for k in frames:
                frames[k].append(obs[k])
            win = window_frames(reference, t, W)
            proprio = np.asarray(env.world.proprio(), dtype=np.float32)
            latent = codec.invert_numpy(win, proprio) if latent_source == "invert" else codec.encode_numpy(win, proprio)
            action = np.concatenate([latent, hand]).astype(np.float32)
            actions.append(action)
            obs, *_ = env.step(action)
            x, y, _, z = env.world.base_pose()
            jerr.append(env.world.joint_positions() - reference[t + 1, :29])
            drift.append(float(np.hypot(x - ref_xy[t + 1, 0], y - ref_xy[t + 1, 1])))
            herr.append(abs(z - float(reference[t + 1, 32])))
    finally:
        env.close()
    return {
        "states": np.stack(states), "actions": np.stack(actions),
        "images": {k: np.stack(v) for k, v in frames.items()},
        "joint_rms": float(np.sqrt(np.mean(np.square(jerr)))),
        "base_drift": float(np.max(drift)), "height_error": float(np.max(herr)),
    }


def split_windows(frames: int, window: int, min_window: int) -> list[tuple[int, int]]:
    """[start, stop) windows of `window` frames; a tail shorter than `min_window` is dropped."""
    out = [(a, min(a + window, frames)) for a in range(0, frames, window)]
    return [(a, b) for a, b in out if b - a >= min_window]


def _failed(kp: float, r: dict, cfg: ReplayConfig) -> list[str]:
    """Every check a window fails, in REASONS order (the first is the reported reason)."""
    return [name for name, bad in zip(REASONS, (kp > cfg.max_keypoint_error, r["joint_rms"] > cfg.max_joint_error,
                                                r["base_drift"] > cfg.max_base_drift,
                                                r["height_error"] > cfg.max_height_error), strict=True) if bad]


def replay_retargeted(rt, codec, cfg: ReplayConfig, fps: float = FPS) -> list[WindowResult]:
    """Replay every window of one retargeted motion (omega0.sim.retarget.Retargeted) and filter it;
    kept windows carry their recording."""
    ref = rt.reference()
    kp_err = rt.keypoint_error.mean(axis=1)  # (T,)
    text = source_instruction(rt.source)
    results = []
    for a, b in split_windows(rt.frames, int(round(cfg.window_s * fps)), int(round(cfg.min_window_s * fps))):
        r = replay_window(ref[a:b], rt.base[a:b], codec, text, render=False, latent_source=cfg.latent_source)
        kp = float(kp_err[a:b].mean())
        failed = _failed(kp, r, cfg)
        res = WindowResult(rt.name, a, b - a - 1, kp, r["joint_rms"], r["base_drift"], r["height_error"],
                           failed[0] if failed else None, failed)
        if res.kept:
            rec = replay_window(ref[a:b], rt.base[a:b], codec, text, render=True, image_size=cfg.image_size,
                                latent_source=cfg.latent_source)
            if not np.allclose(rec["states"], r["states"], atol=1e-5):
                raise RuntimeError(f"{rt.name} window at frame {a}: the rendered replay differs from the filtered one")
            res.states, res.actions, res.images = rec["states"], rec["actions"], rec["images"]
        logger.info("%s [%d, %d): kp %.1f cm, joints %.3f rad, drift %.3f m, height %.3f m -> %s", rt.name, a, b,
                    100 * kp, res.joint_rms, res.base_drift, res.height_error, res.reason or "kept")
        results.append(res)
    return results


def _window_record(res: WindowResult, text: str) -> dict:
    rec = dict(res.images)
    rec[STATE] = res.states.astype(np.float32)
    rec[ACTION] = res.actions.astype(np.float32)
    rec["task"] = text
    return rec


def replay_motions(raws: list[RawMotion], out: str | os.PathLike, cfg: ReplayConfig | None = None,
                   retarget_config=None) -> dict:
    """Canonicalize, retarget, replay, filter and record `raws` into a new dataset at `out`.

    Returns the summary (see `omega0 human replay --json`); the per-window report is also written
    to `out/meta/human_replay.json`. Nothing is written at `out` when no window is kept.
    """
    cfg = cfg or ReplayConfig()
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"human replay: output {out} already exists")
    if not raws:
        raise ValueError("human replay: no motions to replay")
    codec = MotionCodec.load(cfg.controller_dir) if cfg.controller_dir else MotionCodec.load_default()
    retargeter = Retargeter(retarget_config)
    t0 = time.time()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.human.", dir=out.parent))
    root = tmp / "dataset"
    writer = None
    sequences, windows = [], []
    kp_all = []
    try:
        for raw in raws:
            motion: HumanMotion = canonicalize(raw)
            rt = retargeter.retarget(motion)
            kp_all.append(rt.keypoint_error.reshape(-1))
            results = replay_retargeted(rt, codec, cfg, fps=motion.fps)
            text = source_instruction(rt.source)
            for res in results:
                if res.kept:
                    if writer is None:
                        writer = DatasetWriter.create(root, embodiment=EMBODIMENT, fps=int(motion.fps), views=VIEW_KEYS,
                                                      image_size=cfg.image_size, has_smpl=False,
                                                      robot_type="unitree_g1_dex3_sim",
                                                      video_config=VIDEO_PRESETS["lossless"])
                    writer.add_episode(_window_record(res, text))
                    res.states = res.actions = None
                    res.images = {}
                windows.append(res)
            kept = [r for r in results if r.kept]
            sequences.append({"name": rt.name, "source": rt.source, "frames": rt.frames,
                              "scale": round(motion.scale, 4),
                              "keypoint_error_cm": round(float(rt.keypoint_error.mean() * 100), 2),
                              "foot_slip_mm": round(float(rt.foot_slip[rt.contacts].mean() * 1000), 3)
                              if rt.contacts.any() else 0.0,
                              "windows": len(results), "kept": len(kept)})
        summary = _summary(sequences, windows, np.concatenate(kp_all), cfg, time.time() - t0)
        if writer is not None:
            writer.close()
            atomic_write_json(root / REPORT_FILE, {**summary, "per_window": [w.summary() for w in windows]})
            os.replace(root, out)
            summary["out"] = str(out)
        else:
            summary["out"] = None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _summary(sequences: list[dict], windows: list[WindowResult], kp: np.ndarray, cfg: ReplayConfig,
             elapsed: float) -> dict:
    kept = [w for w in windows if w.kept]
    reasons = {r: sum(1 for w in windows if w.reason == r) for r in REASONS}
    return {
        "sequences": len(sequences),
        "windows": len(windows),
        "kept": len(kept),
        "discarded": len(windows) - len(kept),
        "discard_reasons": reasons,
        "failed_checks": {r: sum(1 for w in windows if r in w.failed) for r in REASONS},
        "frames": int(sum(w.frames for w in kept)),
        "keypoint_error_cm": round(float(kp.mean() * 100), 2),
        "tracking_error_rad": round(float(np.mean([w.joint_rms for w in kept])), 4) if kept else None,
        "tracking_error_rad_all": round(float(np.mean([w.joint_rms for w in windows])), 4) if windows else None,
        "thresholds": {"keypoint_error_m": cfg.max_keypoint_error, "joint_rms_rad": cfg.max_joint_error,
                       "base_drift_m": cfg.max_base_drift, "height_error_m": cfg.max_height_error,
                       "window_s": cfg.window_s},
        "latent_source": cfg.latent_source,
        "per_sequence": sequences,
        "seconds": round(elapsed, 1),
    }
