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
NEAR_M = 0.02  # near clip plane (m)
FAR_M = 40.0  # far clip plane (m)


class SceneRenderer:
    """Renders ``VIEW_KEYS`` images of a model's data; ``render(data, views) -> {key: array}``.

    Exo RGB and exo depth come from ONE render pass (colour and depth buffers read together), so
    the three views cost two passes. Depth is metric (reverse-Z buffer linearized as
    ``mujoco.Renderer`` does), stored as uint16 millimetres, clipped to 65535.
    """

    def __init__(self, model: mujoco.MjModel, height: int = 96, width: int = 96,
                 ego_camera: str = EGO_CAMERA, exo_camera: str = EXO_CAMERA):
        self._con = None
        self._gl = None
        self._cam_ids = {}
        for key, cam in ((IMAGE_EGO, ego_camera), (IMAGE_EXO, exo_camera), (DEPTH_EXO, exo_camera)):
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, cam)
            if cid < 0:
                raise KeyError(f"SceneRenderer: camera {cam!r} is not in the model")
            self._cam_ids[key] = cid
        model.vis.quality.offsamples = 0
        model.vis.quality.shadowsize = 0
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
        # clip planes in metres (MuJoCo scales them by the model extent): hands near the head stay visible
        model.vis.map.znear = NEAR_M / model.stat.extent
        model.vis.map.zfar = FAR_M / model.stat.extent
        self.model = model
        self.height, self.width = height, width
        from mujoco import gl_context  # lazy: the sim extra (MuJoCo)

        if gl_context.GLContext is None:
            raise RuntimeError("SceneRenderer: no OpenGL backend; set MUJOCO_GL=egl (or osmesa) before importing "
                               "mujoco")
        self._gl = gl_context.GLContext(width, height)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 2 * model.ngeom))
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._depth = np.empty((height, width), np.float32)

    def _pass(self, data: mujoco.MjData, cam_id: int, depth: bool) -> None:
        self._camera.fixedcamid = cam_id
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self._scene)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX,
                     mujoco.mjtRndFlag.mjRND_FOG, mujoco.mjtRndFlag.mjRND_HAZE):
            self._scene.flags[flag] = 0
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, self._depth if depth else None, self._rect, self._con)

    def _depth_mm(self) -> np.ndarray:
        # The colour pass writes a standard (not reverse-Z) depth buffer in [0, 1]; linearize it.
        extent = self.model.stat.extent
        n = float(self.model.vis.map.znear * extent)
        f = float(self.model.vis.map.zfar * extent)
        z_ndc = 2.0 * np.flipud(self._depth).astype(np.float64) - 1.0
        metres = 2.0 * f * n / (f + n - z_ndc * (f - n))
        metres = np.where(self._depth_far(), 0.0, metres)  # nothing hit: 0 = no reading
        mm = np.nan_to_num(metres, nan=0.0, posinf=0.0, neginf=0.0) * 1000.0
        return np.clip(mm, 0, DEPTH_MAX_MM).round().astype(np.uint16)

    def _depth_far(self) -> np.ndarray:
        return np.flipud(self._depth) >= 1.0

    def render(self, data: mujoco.MjData, views=VIEW_KEYS) -> dict[str, np.ndarray]:
        if self._con is None:
            raise RuntimeError("SceneRenderer.render called after close()")
        unknown = [v for v in views if v not in self._cam_ids]
        if unknown:
            raise KeyError(f"SceneRenderer: unknown view(s) {unknown}; known: {list(VIEW_KEYS)}")
        self._gl.make_current()
        out: dict[str, np.ndarray] = {}
        if IMAGE_EGO in views:
            self._pass(data, self._cam_ids[IMAGE_EGO], depth=False)
            out[IMAGE_EGO] = np.flipud(self._rgb).copy()
        want_exo, want_depth = IMAGE_EXO in views, DEPTH_EXO in views
        if want_exo or want_depth:
            if want_exo and want_depth and self._cam_ids[IMAGE_EXO] != self._cam_ids[DEPTH_EXO]:
                self._pass(data, self._cam_ids[IMAGE_EXO], depth=False)
                out[IMAGE_EXO] = np.flipud(self._rgb).copy()
                want_exo = False
            self._pass(data, self._cam_ids[DEPTH_EXO if want_depth else IMAGE_EXO], depth=want_depth)
            if want_exo:
                out[IMAGE_EXO] = np.flipud(self._rgb).copy()
            if want_depth:
                out[DEPTH_EXO] = self._depth_mm()
        return {k: out[k] for k in views}

    def close(self) -> None:
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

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
