"""Labelled frames from the simulator: the task objects' positions in the robot's heading frame."""

import numpy as np

from omega0.data.keys import IMAGE_EGO, IMAGE_EXO
from omega0.sim.object_labels import heading_frame_positions, labelled_frames, object_bodies


class TurnedWorld:
    """A robot at (1, 2) facing +y (yaw 90°), pelvis at 0.8 m; one apple 1 m ahead of it, 0.3 m up."""

    def base_pose(self):
        return (1.0, 2.0, np.pi / 2, 0.8)

    def body_pos(self, name):
        return {"apple": np.array([1.0, 3.0, 1.1]), "basket": np.array([0.5, 2.0, 0.8])}[name]


def test_heading_frame_is_the_robots():
    got = heading_frame_positions(TurnedWorld(), ["apple", "basket"])
    np.testing.assert_allclose(got, [[1.0, 0.0, 0.3], [0.0, 0.5, 0.0]], atol=1e-12)  # ahead; to its left


def test_labelled_frames_from_the_expert():
    frames = labelled_frames("pick_and_place", [90001], every=4, max_steps=12, progress=False)
    assert frames.bodies == ["table", "apple", "basket", "distractor"]
    n = len(frames.positions)
    assert n == 4 and frames.positions.shape == (n, 4, 3)  # frames 0, 4, 8 and the last observation
    for view in (IMAGE_EGO, IMAGE_EXO):
        assert frames.images[view].shape[0] == n and frames.images[view].dtype == np.uint8
    assert np.all(frames.seeds == 90001)
    assert 0.2 < frames.positions[0, 1, 0] < 1.6  # the apple starts ahead of the robot


def test_object_bodies_in_layout_order():
    class Layout:
        task = "t"
        records = {"a": {"body": "apple"}, "fruits": [{"body": "f0"}, {"body": "f1"}], "r": {"regions": {}}}

    assert object_bodies(Layout()) == ["apple", "f0", "f1"]
