"""A policy server request's arrays, checked before anything reaches the policy (a bad one is a ProtocolError
reply): its observation against the served policy's metadata (state dimension, views, image size), and its
optional float arrays (the RTC prefix, the initial noise).

The observation is one frame (state (S,), images (H, W, 3) or (H, W)) or, in a batched request, a batch
of them with one leading dimension shared by every array; the task is a string or one per batch item.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np

from omega0.data.keys import DEPTH_EXO, STATE, TASK, VIEW_KEYS
from omega0.runtime.protocol import ProtocolError

logger = logging.getLogger(__name__)


def check_observation(obs, batched: bool, meta: dict, *, max_batch: int,
                      required_views: Callable[[list[str]], set[str]],
                      check_task: Callable[[str, str], None]) -> tuple[dict[str, Any], int]:
    """(numpy observation, batch size) of a request's observation; `required_views(tasks)` names the views
    the policy reads for those tasks, `check_task(name, task)` refuses an instruction (e.g. too long)."""
    if not isinstance(obs, dict):
        raise ProtocolError("'observation' must be a map of observation keys")
    lead = _LeadingDim(batched, max_batch)
    out: dict[str, Any] = {STATE: _state(obs, meta, lead)}
    n = lead.batch or 1
    task = obs.get(TASK)
    if isinstance(task, str):
        task = [task] * n
    if not (isinstance(task, list) and len(task) == n and all(isinstance(s, str) for s in task)):
        raise ProtocolError(f"observation[{TASK!r}] must be a string or a list of {n} strings")
    for t in set(task):
        check_task(f"observation[{TASK!r}]", t)
    required = required_views(task)
    for key in meta["views"]:
        img = obs.get(key)
        if img is None and key not in required:
            continue
        out[key] = _image(key, img, meta, lead)
    extra = set(obs) - set(out) - {TASK} - set(VIEW_KEYS)
    if extra:
        logger.debug("ignoring observation keys %s", sorted(extra))
    if lead.batch is not None and lead.unbatched:
        raise ProtocolError(f"observation: {lead.unbatched} have no batch dim while others have batch {lead.batch}")
    if batched and lead.batch is None:  # unbatched input: add the batch dim
        out = {k: v[None] for k, v in out.items()}
    out[TASK] = task
    return out, n


class _LeadingDim:
    """The batch dimension the arrays of one observation share (None while every array is unbatched)."""

    def __init__(self, batched: bool, max_batch: int) -> None:
        self.batched, self.max_batch = batched, max_batch
        self.batch: int | None = None
        self.unbatched: list[str] = []

    def __call__(self, key: str, arr: np.ndarray, item_ndim: int) -> None:
        if self.batched and arr.ndim == item_ndim + 1:
            b = arr.shape[0]
        elif arr.ndim == item_ndim:
            b = None
            self.unbatched.append(key)
        else:
            raise ProtocolError(f"observation[{key!r}]: {arr.ndim} dims, expected {item_ndim}"
                                + (f" or {item_ndim + 1} (batched)" if self.batched else ""))
        if b is not None:
            if not 1 <= b <= self.max_batch:
                raise ProtocolError(f"observation[{key!r}]: batch {b} not in [1, {self.max_batch}]")
            if self.batch is not None and self.batch != b:
                raise ProtocolError(f"observation[{key!r}]: batch {b} differs from {self.batch}")
            self.batch = b


def _state(obs: dict, meta: dict, lead: _LeadingDim) -> np.ndarray:
    state = obs.get(STATE)
    if not isinstance(state, np.ndarray):
        raise ProtocolError(f"observation[{STATE!r}] missing or not an array")
    if state.dtype.kind != "f" or state.shape[-1:] != (meta["state_dim"],):
        raise ProtocolError(f"observation[{STATE!r}]: float array (..., {meta['state_dim']}) expected, "
                            f"got {state.dtype} {tuple(state.shape)}")
    lead(STATE, state, 1)
    return finite_float32(state, f"observation[{STATE!r}]")


def _image(key: str, img, meta: dict, lead: _LeadingDim) -> np.ndarray:
    """An RGB view uint8 (..., H, W, 3) or the depth view uint16 (..., H, W), at the metadata's image size."""
    if not isinstance(img, np.ndarray):
        raise ProtocolError(f"observation[{key!r}] missing or not an array (views: {meta['views']})")
    depth = key == DEPTH_EXO
    want_dtype, item_ndim = (np.uint16, 2) if depth else (np.uint8, 3)
    if img.dtype != want_dtype:
        raise ProtocolError(f"observation[{key!r}]: dtype {img.dtype}, expected {np.dtype(want_dtype)}")
    lead(key, img, item_ndim)
    hw = tuple(img.shape[-2:]) if depth else tuple(img.shape[-3:-1])
    if not depth and img.shape[-1] != 3:
        raise ProtocolError(f"observation[{key!r}]: last dim {img.shape[-1]}, expected 3 (RGB)")
    size = meta.get("image_size")
    if size is not None and hw != tuple(size):
        raise ProtocolError(f"observation[{key!r}]: image {hw}, expected {tuple(size)}")
    if min(hw) < 1 or max(hw) > 4096:
        raise ProtocolError(f"observation[{key!r}]: image size {hw} out of bounds")
    return img


def finite_float32(arr: np.ndarray, name: str) -> np.ndarray:
    """`arr` as float32, refused if it holds NaN or inf before or after the cast
    (a float64 1e300 is finite but becomes inf in float32)."""
    with np.errstate(over="ignore"):
        out = arr.astype(np.float32)
    if not np.all(np.isfinite(out)):
        what = "NaN or inf" if not np.all(np.isfinite(arr)) else "values beyond the float32 range (inf after the cast)"
        raise ProtocolError(f"{name} contains {what}")
    return out


def optional_array(msg: dict[str, Any], name: str, shape: tuple[int | None, ...], max_len: int | None = None):
    arr = msg.get(name)
    if arr is None:
        return None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind != "f":
        raise ProtocolError(f"'{name}' must be a float array or absent")
    if arr.ndim == len(shape) - 1:
        arr = arr[None]
    if arr.ndim != len(shape) or any(w is not None and s != w for s, w in zip(arr.shape, shape, strict=True)):
        raise ProtocolError(f"'{name}': shape {tuple(arr.shape)}, expected "
                            f"{tuple('M' if w is None else w for w in shape)}")
    if max_len is not None and arr.shape[1] > max_len:
        raise ProtocolError(f"'{name}': length {arr.shape[1]} exceeds the horizon {max_len}")
    return finite_float32(arr, f"'{name}'")
