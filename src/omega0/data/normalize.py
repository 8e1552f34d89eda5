"""`NormStats`: the normalization shared by training and deployment (the paper's A.2).

- action latent (first 64 dims): mean-std, (x - mean) / std
- action hand commands (last 2 dims) and the whole state: min-max to [0, 1], (x - min) / (max - min)
- zero-range guard: a std or range below `eps` is replaced by 1 (the dimension is only shifted)
- the inverse is the exact algebraic inverse (no clipping), so unnormalize(normalize(x)) == x
  up to floating-point rounding.

Stats are computed by streaming a dataset's frame tables (exact count/mean/std/min/max) and
merge exactly across datasets from those five numbers. A policy refuses stats of another
embodiment or dimension (`check_embodiment`); there is no silent pass-through.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from omega0.data.dataset import iter_frame_tables
from omega0.data.format import DatasetMeta
from omega0.data.keys import ACTION, STATE
from omega0.data.stats import RunningStats
from omega0.embodiment import ACTION_DIM, HAND_COMMAND_DIM, LATENT_DIM, Embodiment, get_embodiment
from omega0.fileio import atomic_write_json

NORM_STATS_VERSION = 1
EPS = 1e-6


@dataclass(frozen=True)
class _Moments:
    count: int
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @classmethod
    def from_running(cls, r: RunningStats) -> _Moments:
        if r.count == 0:
            raise ValueError("no frames to compute statistics from")
        return cls(int(r.count), r.mean.copy(), r.std.copy(), r.min.copy(), r.max.copy())

    def running(self) -> RunningStats:
        return RunningStats.from_moments(self.count, self.mean, self.std, self.min, self.max)

    def to_dict(self) -> dict:
        return {"count": self.count, "mean": self.mean.tolist(), "std": self.std.tolist(), "min": self.min.tolist(),
                "max": self.max.tolist()}

    @classmethod
    def from_dict(cls, d: dict, dim: int, what: str) -> _Moments:
        try:
            m = cls(int(d["count"]), *(np.asarray(d[k], dtype=np.float64) for k in ("mean", "std", "min", "max")))
        except KeyError as exc:
            raise ValueError(f"norm stats {what}: missing {exc}") from None
        for k in ("mean", "std", "min", "max"):
            if getattr(m, k).shape != (dim,):
                raise ValueError(f"norm stats {what}.{k}: expected {dim} values, got {getattr(m, k).shape}")
            if not np.isfinite(getattr(m, k)).all():
                raise ValueError(f"norm stats {what}.{k}: non-finite values")
        return m


class NormStats:
    """Per-dimension statistics of state and action for one embodiment. See the module docstring."""

    def __init__(self, embodiment: str | Embodiment, state: _Moments, action: _Moments, eps: float = EPS):
        emb = embodiment if isinstance(embodiment, Embodiment) else get_embodiment(embodiment)
        self._emb = emb
        self.state, self.action, self.eps = state, action, float(eps)
        if state.mean.shape != (emb.state_dim,):
            raise ValueError(f"norm stats: state has {state.mean.shape[0]} dims, embodiment {emb.name!r} needs "
                             f"{emb.state_dim}")
        if action.mean.shape != (ACTION_DIM,):
            raise ValueError(f"norm stats: action has {action.mean.shape[0]} dims, expected {ACTION_DIM}")
        # offset and scale per dimension: y = (x - offset) / scale
        lat, hand = slice(0, LATENT_DIM), slice(LATENT_DIM, LATENT_DIM + HAND_COMMAND_DIM)
        a_off = np.empty(ACTION_DIM)
        a_scale = np.empty(ACTION_DIM)
        a_off[lat], a_scale[lat] = action.mean[lat], action.std[lat]
        a_off[hand], a_scale[hand] = action.min[hand], action.max[hand] - action.min[hand]
        s_off, s_scale = state.min.copy(), state.max - state.min
        self._state_affine = (s_off, np.where(s_scale < self.eps, 1.0, s_scale))
        self._action_affine = (a_off, np.where(a_scale < self.eps, 1.0, a_scale))

    # ------------------------------------------------------------------ construction
    @property
    def embodiment(self) -> str:
        return self._emb.name

    @property
    def state_dim(self) -> int:
        return self._emb.state_dim

    @classmethod
    def from_arrays(cls, state: np.ndarray, action: np.ndarray, embodiment: str | Embodiment) -> NormStats:
        """From arrays (N, S) and (N, 66) (or lists of such arrays, e.g. per episode)."""
        emb = embodiment if isinstance(embodiment, Embodiment) else get_embodiment(embodiment)
        rs, ra = RunningStats(emb.state_dim), RunningStats(ACTION_DIM)
        for arr, run, dim, what in ((state, rs, emb.state_dim, "state"), (action, ra, ACTION_DIM, "action")):
            parts = arr if isinstance(arr, (list, tuple)) else [arr]
            for p in parts:
                p = np.asarray(p)
                if p.ndim != 2 or p.shape[1] != dim:
                    raise ValueError(f"{what} must be (N, {dim}) for embodiment {emb.name!r}, got {p.shape}")
                if not np.isfinite(p).all():
                    raise ValueError(f"{what} has NaN/inf values")
                run.update(p)
        return cls(emb, _Moments.from_running(rs), _Moments.from_running(ra))

    @classmethod
    def from_dataset(cls, root: str | Path, embodiment: str | Embodiment | None = None) -> NormStats:
        """Stream a dataset's frame tables (one data file at a time)."""
        meta = DatasetMeta.load(root, embodiment=embodiment)
        if meta.num_frames == 0:
            raise ValueError(f"{root}: dataset has no frames")
        runs = {STATE: RunningStats(meta.embodiment.state_dim), ACTION: RunningStats(ACTION_DIM)}
        for key, arr in iter_frame_tables(meta, [STATE, ACTION]):
            if not np.isfinite(arr).all():
                raise ValueError(f"{root}: {key!r} has NaN/inf values (run `omega0 data validate`)")
            runs[key].update(arr)
        return cls(meta.embodiment, _Moments.from_running(runs[STATE]), _Moments.from_running(runs[ACTION]))

    @classmethod
    def merge(cls, stats: list[NormStats]) -> NormStats:
        """Statistics of the union of the datasets (exact, from count/mean/std/min/max)."""
        stats = list(stats)
        if not stats:
            raise ValueError("NormStats.merge needs at least one NormStats")
        names = {s.embodiment for s in stats}
        if len(names) != 1:
            raise ValueError(f"cannot merge norm stats of different embodiments: {sorted(names)}")
        rs, ra = stats[0].state.running(), stats[0].action.running()
        for s in stats[1:]:
            rs.merge_(s.state.running())
            ra.merge_(s.action.running())
        return cls(stats[0]._emb, _Moments.from_running(rs), _Moments.from_running(ra), eps=stats[0].eps)

    # ------------------------------------------------------------------ checks
    def check_embodiment(self, embodiment: str | Embodiment) -> None:
        emb = embodiment if isinstance(embodiment, Embodiment) else get_embodiment(embodiment)
        if emb.name != self.embodiment or emb.state_dim != self.state_dim:
            raise ValueError(
                f"norm stats are for embodiment {self.embodiment!r} (state {self.state_dim}), "
                f"not {emb.name!r} (state {emb.state_dim})"
            )

    # ------------------------------------------------------------------ transforms
    @staticmethod
    def _apply(x, affine, dim: int, what: str, inverse: bool):
        off, scale = affine
        if x.shape[-1] != dim:
            raise ValueError(f"{what}: last dimension must be {dim}, got shape {tuple(x.shape)}")
        if isinstance(x, torch.Tensor):
            dtype = x.dtype if x.is_floating_point() else torch.float32
            off_t = torch.as_tensor(off, dtype=dtype, device=x.device)
            scale_t = torch.as_tensor(scale, dtype=dtype, device=x.device)
            x = x.to(dtype)
            return x * scale_t + off_t if inverse else (x - off_t) / scale_t
        x = np.asarray(x)
        dtype = x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32
        off_a, scale_a = off.astype(dtype), scale.astype(dtype)
        x = x.astype(dtype, copy=False)
        return x * scale_a + off_a if inverse else (x - off_a) / scale_a

    def normalize_state(self, x):
        return self._apply(x, self._state_affine, self.state_dim, "state", inverse=False)

    def unnormalize_state(self, x):
        return self._apply(x, self._state_affine, self.state_dim, "state", inverse=True)

    def normalize_action(self, x):
        return self._apply(x, self._action_affine, ACTION_DIM, "action", inverse=False)

    def unnormalize_action(self, x):
        return self._apply(x, self._action_affine, ACTION_DIM, "action", inverse=True)

    # ------------------------------------------------------------------ serialization
    def to_dict(self) -> dict:
        return {
            "version": NORM_STATS_VERSION,
            "embodiment": self.embodiment,
            "state_dim": self.state_dim,
            "action_dim": ACTION_DIM,
            "eps": self.eps,
            "scheme": {"state": "minmax01", "action[:64]": "meanstd", "action[64:66]": "minmax01"},
            "state": self.state.to_dict(),
            "action": self.action.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> NormStats:
        if not isinstance(d, dict) or "embodiment" not in d:
            raise ValueError("norm stats: expected a dict with 'embodiment', 'state' and 'action'")
        if int(d.get("version", 0)) != NORM_STATS_VERSION:
            raise ValueError(f"norm stats version {d.get('version')!r} is not {NORM_STATS_VERSION}")
        emb = get_embodiment(d["embodiment"])
        if int(d.get("state_dim", emb.state_dim)) != emb.state_dim:
            raise ValueError(f"norm stats: state_dim {d['state_dim']} does not match embodiment {emb.name!r} "
                             f"({emb.state_dim})")
        if int(d.get("action_dim", ACTION_DIM)) != ACTION_DIM:
            raise ValueError(f"norm stats: action_dim {d['action_dim']} is not {ACTION_DIM}")
        return cls(
            emb,
            _Moments.from_dict(d["state"], emb.state_dim, "state"),
            _Moments.from_dict(d["action"], ACTION_DIM, "action"),
            eps=float(d.get("eps", EPS)),
        )

    def save(self, path: str | Path) -> None:
        atomic_write_json(Path(path), self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> NormStats:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: norm stats file missing")
        try:
            return cls.from_dict(json.loads(path.read_text()))
        except (json.JSONDecodeError, ValueError) as exc:
            raise ValueError(f"{path}: {exc}") from exc

    def fingerprint(self) -> str:
        """sha256 of the canonical JSON (sorted keys, no whitespace) of `to_dict()`."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, NormStats) and self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return (f"NormStats(embodiment={self.embodiment!r}, frames={self.state.count}, "
                f"fingerprint={self.fingerprint()[:12]})")
