"""clean_bed: the layout, and a checker that reads the simulation (constructed states)."""

import numpy as np

from omega0.sim.tasks import make_task
from omega0.sim.tasks.clean_bed import BALL_RADIUS, PAN_FLOOR, heading_error
from omega0.sim.tasks.common import region_from

from sim_fixtures import task_world


def test_layout_is_a_function_of_the_seed_and_the_balls_lie_on_the_bed():
    from omega0.sim.scene import new_scene

    task = make_task("clean_bed")
    a = task.build(new_scene(), np.random.default_rng(7)).to_json()
    assert a == task.build(new_scene(), np.random.default_rng(7)).to_json()
    assert a != task.build(new_scene(), np.random.default_rng(8)).to_json()
    _, layout, world = task_world("clean_bed", 0)
    world.hold(30)
    bed_h = layout.params["bed_height"]
    for b in layout.records["balls"]:
        p = world.body_pos(b["body"])
        assert abs(p[2] - (bed_h + BALL_RADIUS)) < 0.005  # resting on the mattress, not in the dustpan
    # The dustpan opens toward the balls: they lie out of its opening, in a row along its axis.
    rot = world.body_mat("dustpan")
    opening = rot @ np.array([0.0, -1.0, 0.0])
    for b in layout.records["balls"]:
        assert np.dot(world.body_pos(b["body"]) - world.body_pos("dustpan"), opening) > 0.1
    # The basket is on the robot's left.
    x, y, yaw = layout.robot_start
    local = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]]) @ (world.body_pos("basket")[:2] - [x,
                                                                                                                   y])
    assert local[1] > 0.5
    assert "3 paper balls" in make_task("clean_bed").instruction(layout)


def _weld(world, side: str, body: str) -> None:
    world._weld(0 if side == "left" else 1, world.model.body(body).id)


def test_clean_bed_checker_reads_the_simulation():
    task, layout, world = task_world("clean_bed", 1)
    assert task.check(world, layout) == [False, False, False, False]
    balls = [b["body"] for b in layout.records["balls"]]
    # Obtained: one hand holds the brush, the other the dustpan (either way round); one is not enough.
    _weld(world, "right", "brush")
    assert task.check(world, layout)[0] is False
    _weld(world, "left", "dustpan")
    assert task.check(world, layout)[0] is True
    # Swept: every ball inside the dustpan (on its floor); two of three is not.
    pan = region_from(layout.records["dustpan"]["inside"])
    c, rot = world.region_pose(pan)
    floor = world.body_pos("dustpan")[2] + PAN_FLOOR + BALL_RADIUS + 0.001
    for i, b in enumerate(balls[:2]):
        world.set_body_pose(b, c + rot @ np.array([0.06 * (i - 0.5), 0.04, 0.0]) + [0, 0, floor - c[2]])
    assert task.check(world, layout)[1] is False
    world.set_body_pose(balls[2], c + rot @ np.array([0.0, -0.03, 0.0]) + [0, 0, floor - c[2]])
    cond = task.check(world, layout)
    assert cond[1] is True
    # In the dustpan and held, but on the mattress and facing the bed: not carried toward the basket.
    assert cond[2] is False
    assert heading_error(world, world.body_pos("basket")[:2]) > 0.5
    # Dumped: all balls resting inside the basket (dropped from above its rim, they count once in it).
    inside = region_from(layout.records["basket"]["regions"]["inside"])
    bc, _ = world.region_pose(inside)
    bottom = bc[2] - inside.half_size[2] + 0.02 + BALL_RADIUS
    for i, b in enumerate(balls):
        world.set_body_pose(b, [bc[0] + 0.06 * (i - 1), bc[1], bottom + 0.30])
    assert task.check(world, layout)[3] is False
    world.hold(30)
    assert task.check(world, layout)[3] is True


def test_heading_error():
    class W:
        def __init__(self, yaw):
            self.yaw = yaw

        def base_pose(self):
            return (0.0, 0.0, self.yaw, 0.75)

    assert heading_error(W(np.pi / 2), (0.0, 1.0)) < 1e-9
    assert abs(heading_error(W(0.0), (0.0, 1.0)) - np.pi / 2) < 1e-9
    assert abs(heading_error(W(3.0), (1.0, 0.0)) - 3.0) < 1e-9
