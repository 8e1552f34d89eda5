"""Rendering: shapes, dtypes, no NaN, depth in millimetres, the views see the scene, contact sheets."""

import numpy as np
import pytest

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, VIEW_KEYS
from omega0.sim import scene as S
from omega0.sim.render import SceneRenderer, contact_sheet, depth_to_rgb
from omega0.sim.world import World


@pytest.fixture(scope="module")
def world():
    spec = S.new_scene()
    S.add_table(spec, "table", (0.75, 0.0), height=0.75, rgba=(0.9, 0.1, 0.1, 1.0))
    w = World(spec)
    yield w
    w.close()


def test_views_shapes_dtypes_and_content(world):
    imgs = world.render()
    assert list(imgs) == list(VIEW_KEYS)
    for k in (IMAGE_EGO, IMAGE_EXO):
        assert imgs[k].shape == (96, 96, 3) and imgs[k].dtype == np.uint8
        assert imgs[k].std() > 5.0  # not a blank frame
    d = imgs[DEPTH_EXO]
    assert d.shape == (96, 96) and d.dtype == np.uint16
    # exo camera is ~2-4 m from the scene: depth in millimetres, none missing
    assert 500 < np.median(d) < 6000 and d.min() > 0
    # the red table top is straight ahead of the ego camera: the image centre-bottom is red
    ego = imgs[IMAGE_EGO].astype(int)
    red = (ego[..., 0] > 120) & (ego[..., 1] < 90) & (ego[..., 2] < 90)
    assert red[48:, 24:72].mean() > 0.3
    # the robot moves -> the ego image changes; the exo camera is fixed in the room
    before = world.render((IMAGE_EGO, IMAGE_EXO))
    t = world.current_target().replace(yaw_rate=1.5)
    for _ in range(10):
        world.apply_target(t)
    after = world.render((IMAGE_EGO, IMAGE_EXO))
    assert np.abs(after[IMAGE_EGO].astype(int) - before[IMAGE_EGO]).mean() > 5.0
    world.reset()


def test_subset_of_views_and_bad_view(world):
    out = world.render((DEPTH_EXO,))
    assert list(out) == [DEPTH_EXO]
    with pytest.raises(KeyError, match="unknown view"):
        world.render(("observation.images.wrist",))


def test_renderer_close_and_errors(world):
    r = SceneRenderer(world.model, 32, 48)
    out = r.render(world.data, (IMAGE_EXO,))
    assert out[IMAGE_EXO].shape == (32, 48, 3)
    r.close()
    with pytest.raises(RuntimeError, match="after close"):
        r.render(world.data)
    with pytest.raises(KeyError, match="camera"):
        SceneRenderer(world.model, ego_camera="nope")


def test_contact_sheet():
    rgb = np.zeros((10, 12, 3), np.uint8)
    depth = np.full((10, 12), 1500, np.uint16)
    sheet = contact_sheet([rgb, depth, rgb], cols=2, pad=1)
    assert sheet.shape == (2 * 11 + 1, 2 * 13 + 1, 3) and sheet.dtype == np.uint8
    g = depth_to_rgb(np.array([[0, 1000, 2000]], np.uint16), max_mm=2000)
    assert g[0, 0, 0] == 0 and g[0, 1, 0] > g[0, 2, 0]
    with pytest.raises(ValueError):
        contact_sheet([])
