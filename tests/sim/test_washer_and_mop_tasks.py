"""Checkers of pick_clothes_from_washing_machine and mop_floor read the simulation."""

import numpy as np

from sim_fixtures import task_world


def test_washer_checker_follows_door_and_cloth():
    task, layout, world = task_world("pick_clothes_from_washing_machine", 0)
    joint = layout.records["washer"]["joint"]
    assert world.joint_pos(joint) == 0.0
    assert task.check(world, layout) == [False, False, False, True]  # closed, the cloth inside
    world.set_joint_pos(joint, 1.5)
    assert task.check(world, layout)[:2] == [True, False]
    # Half out of the opening is not "completely" out.
    c = world.body_pos("cloth")
    front = world.body_pos("washer_box")[0] - 0.275
    world.set_body_pose("cloth", [front, c[1], c[2]])
    assert task.check(world, layout)[1] is False
    box = world.body_pos("box")
    world.set_body_pose("cloth", box + np.array([0.0, 0.0, 0.05]))
    world.hold(30)
    assert task.check(world, layout)[1:3] == [True, True]
    world.set_joint_pos(joint, 0.0)
    assert task.check(world, layout)[3] is True


def test_mop_stands_in_its_holder_and_checker_needs_a_held_moving_mop():
    task, layout, world = task_world("mop_floor", 0)
    n = layout.params["num_stains"]
    assert 2 <= n <= 3 and str(n) in task.instruction(layout)
    world.hold(30)
    assert world.body_mat("mop")[2, 2] > 0.999  # upright
    assert task.check(world, layout) == [False, False, False]
    for st in layout.records["stains"]:
        assert world.stain(st["name"]) == 1.0
    # The head resting over the target region but not held, not moving: no mopping contact.
    tx, ty = layout.params["target_xy"]
    world.set_body_pose("mop", [tx, ty, 0.0], [1.0, 0.0, 0.0, 0.0])
    assert task.check(world, layout)[1] is False
