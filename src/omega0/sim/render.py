"""Offscreen rendering of the three dataset views: ego RGB, exo RGB, exo depth (uint16 mm).

One ``mujoco.Renderer`` per world (software EGL/OSMesa rendering is slow with shadows,
reflections and multisampling, so they are all off). Set ``MUJOCO_GL=egl`` (default here) or
``osmesa`` before the first import of mujoco's GL. Close renderers (``close()``) when done.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, VIEW_KEYS  # noqa: E402
from omega0.sim.robot import EGO_CAMERA  # noqa: E402
from omega0.sim.scene import EXO_CAMERA  # noqa: E402

DEPTH_MAX_MM = 65535


class SceneRenderer:
    """Renders ``VIEW_KEYS`` images of a model's data; ``render(data, views) -> {key: array}``."""

    def __init__(self, model: mujoco.MjModel, height: int = 96, width: int = 96,
                 ego_camera: str = EGO_CAMERA, exo_camera: str = EXO_CAMERA):
        for cam in (ego_camera, exo_camera):
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam) < 0:
                raise KeyError(f"SceneRenderer: camera {cam!r} is not in the model")
        model.vis.quality.offsamples = 0
        model.vis.quality.shadowsize = 0
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        self.model = model
        self.height, self.width = height, width
        self.cameras = {IMAGE_EGO: ego_camera, IMAGE_EXO: exo_camera, DEPTH_EXO: exo_camera}
        self._r = mujoco.Renderer(model, height=height, width=width)
        self._option = mujoco.MjvOption()
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX,
                     mujoco.mjtRndFlag.mjRND_FOG, mujoco.mjtRndFlag.mjRND_HAZE):
            self._r.scene.flags[flag] = 0
        self._depth = False

    def _set_depth(self, on: bool) -> None:
        if on != self._depth:
            (self._r.enable_depth_rendering if on else self._r.disable_depth_rendering)()
            self._depth = on

    def render(self, data: mujoco.MjData, views=VIEW_KEYS) -> dict[str, np.ndarray]:
        if self._r is None:
            raise RuntimeError("SceneRenderer.render called after close()")
        unknown = [v for v in views if v not in self.cameras]
        if unknown:
            raise KeyError(f"SceneRenderer: unknown view(s) {unknown}; known: {list(VIEW_KEYS)}")
        out: dict[str, np.ndarray] = {}
        last_cam = None
        # depth last, so the exo scene is updated once for RGB and depth
        for key in sorted(views, key=lambda k: (k == DEPTH_EXO, self.cameras[k] != EGO_CAMERA)):
            cam = self.cameras[key]
            if cam != last_cam:
                self._r.update_scene(data, camera=cam, scene_option=self._option)
                for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
                    self._r.scene.flags[flag] = 0
                last_cam = cam
            if key == DEPTH_EXO:
                self._set_depth(True)
                depth = self._r.render()  # metres, float32 (H, W)
                out[key] = np.clip(np.nan_to_num(depth, nan=0.0, posinf=0.0) * 1000.0, 0, DEPTH_MAX_MM).round().astype(np.uint16)
            else:
                self._set_depth(False)
                out[key] = np.ascontiguousarray(self._r.render(), dtype=np.uint8)
        return {k: out[k] for k in views}

    def close(self) -> None:
        if self._r is not None:
            self._r.close()
            self._r = None

    def __del__(self):  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass


def depth_to_rgb(depth_mm: np.ndarray, max_mm: float | None = None) -> np.ndarray:
    """uint16 mm depth (H, W) -> uint8 grey (H, W, 3), near = bright; for viewing only."""
    d = depth_mm.astype(np.float32)
    valid = d > 0
    top = float(max_mm or (np.percentile(d[valid], 99) if valid.any() else 1.0))
    g = np.where(valid, 1.0 - np.clip(d / max(top, 1.0), 0.0, 1.0), 0.0)
    return np.repeat((g * 255).astype(np.uint8)[..., None], 3, axis=-1)


def contact_sheet(images, cols: int | None = None, pad: int = 2) -> np.ndarray:
    """Tile images (list or dict of (H,W,3) uint8 or (H,W) uint16 depth) into one uint8 (H', W', 3) sheet."""
    items = list(images.values()) if isinstance(images, dict) else list(images)
    if not items:
        raise ValueError("contact_sheet: no images")
    tiles = [depth_to_rgb(im) if im.ndim == 2 else np.asarray(im, dtype=np.uint8) for im in items]
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    cols = cols or len(tiles)
    rows = (len(tiles) + cols - 1) // cols
    sheet = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        sheet[y : y + t.shape[0], x : x + t.shape[1]] = t
    return sheet
