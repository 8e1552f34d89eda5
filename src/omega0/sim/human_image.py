"""A picture of retargeting: human keypoints beside the G1 rendered in the retargeted pose."""

from __future__ import annotations

import os

from omega0.embodiment import G1_BODY_JOINTS
from omega0.sim.scene import new_scene

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from omega0.data.human_motion import KP  # noqa: E402

# Keypoint pairs drawn as bones.
BONES = [("pelvis", "spine"), ("spine", "head")] + [
    pair for s in ("left", "right") for pair in (
        ("pelvis", f"{s}_hip"), (f"{s}_hip", f"{s}_knee"), (f"{s}_knee", f"{s}_ankle"), (f"{s}_ankle", f"{s}_toe"),
        ("spine", f"{s}_shoulder"), (f"{s}_shoulder", f"{s}_elbow"), (f"{s}_elbow", f"{s}_wrist"))]


def _camera(lookat: np.ndarray, azimuth: float = 120.0, distance: float = 2.6, elevation: float = -8.0):
    cam = mujoco.MjvCamera()
    cam.lookat[:] = lookat
    cam.azimuth, cam.elevation, cam.distance = azimuth, elevation, distance
    return cam


def _project(points: np.ndarray, cam, size: int, fovy: float) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points seen by a MuJoCo free camera (perspective)."""
    az, el = np.deg2rad(cam.azimuth), np.deg2rad(cam.elevation)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    eye = np.asarray(cam.lookat) - cam.distance * fwd
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = points - eye
    depth = rel @ fwd
    f = 0.5 * size / np.tan(np.deg2rad(fovy) / 2)
    return np.stack([size / 2 + f * (rel @ right) / depth, size / 2 - f * (rel @ up) / depth], axis=1)


def retarget_strip(rt, frames: int = 6, size: int = 240) -> np.ndarray:
    """(2*size, frames*size, 3) uint8: evenly spaced frames of a Retargeted motion (omega0.sim.retarget),
    the human keypoints on top, the G1 in the retargeted pose below, from the same camera."""
    spec = new_scene()
    model = spec.compile()
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[model.joint(n).id] for n in G1_BODY_JOINTS]
    base = model.jnt_qposadr[model.joint("floating_base_joint").id]
    renderer = mujoco.Renderer(model, size, size)
    fovy = float(model.vis.global_.fovy)
    picks = np.linspace(0, rt.frames - 1, frames).round().astype(int)
    top, bottom = [], []
    try:
        for t in picks:
            data.qpos[:] = model.qpos0
            data.qpos[qadr] = rt.joints[t]
            x, y, yaw, z = rt.base[t]
            data.qpos[base : base + 7] = (x, y, z, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
            mujoco.mj_forward(model, data)
            cam = _camera(np.array([x, y, max(0.6, z - 0.15)]))  # follow the pelvis up a box
            renderer.update_scene(data, camera=cam)
            bottom.append(renderer.render().copy())
            img = Image.new("RGB", (size, size), (245, 245, 245))
            draw = ImageDraw.Draw(img)
            px = _project(rt.human[t], cam, size, fovy)
            ground = _project(np.array([[x - 0.6, y, 0.0], [x + 0.6, y, 0.0]]), cam, size, fovy)
            draw.line([tuple(ground[0]), tuple(ground[1])], fill=(170, 170, 170), width=1)
            for a, b in BONES:
                draw.line([tuple(px[KP[a]]), tuple(px[KP[b]])], fill=(40, 90, 200), width=3)
            for p in px:
                draw.ellipse([p[0] - 3, p[1] - 3, p[0] + 3, p[1] + 3], fill=(200, 60, 40))
            draw.text((4, 4), f"t={t / rt.fps:.1f}s", fill=(0, 0, 0))
            top.append(np.asarray(img))
    finally:
        renderer.close()
    return np.concatenate([np.concatenate(top, axis=1), np.concatenate(bottom, axis=1)], axis=0)
