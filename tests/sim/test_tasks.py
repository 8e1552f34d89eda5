"""Every registered task builds, resets and steps; stage names, layouts and checkers are honest."""

import json
from pathlib import Path

import numpy as np
import pytest

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.sim.env import HouseholdEnv
from omega0.sim.tasks import TASKS, make_task

from sim_fixtures import task_world

# The ordered progress stages of the 11 evaluated tasks, verbatim from the paper's Appendix C.2 (its
# task_stages.yaml as JSON, kept in the repository).
STAGES_JSON = Path(__file__).resolve().parents[1] / "fixtures" / "task_stages.json"
REQUIRED = {"pick_and_place", "arrange_fruit_in_the_closet", "put_apple_and_close_drawer", "wipe_table",
            "pick_garbage", "retrieve_from_fridge"}


def test_registry_has_the_six_tasks():
    assert REQUIRED <= set(TASKS)
    with pytest.raises(KeyError, match="did you mean 'wipe_table'"):
        make_task("wipe_tabel")


@pytest.mark.parametrize("name", sorted(TASKS))
def test_task_builds_resets_and_steps(name):
    """mujoco_playground-style smoke test: shapes, dtypes, no NaNs, stage bookkeeping."""
    with HouseholdEnv(name, seed=3) as env:
        obs = env.reset(seed=3)
        task = env.task
        assert obs[STATE].shape == (49,) and obs[STATE].dtype == np.float32
        assert obs[IMAGE_EGO].shape == (96, 96, 3) and obs[IMAGE_EGO].dtype == np.uint8
        assert obs[IMAGE_EXO].shape == (96, 96, 3)
        assert obs[DEPTH_EXO].shape == (96, 96) and obs[DEPTH_EXO].dtype == np.uint16
        assert isinstance(obs[TASK], str) and len(obs[TASK]) > 10
        assert len(task.stages) >= 3 and task.time_limit_s > 0
        cond = task.check(env.world, env.layout)
        assert len(cond) == len(task.stages) and all(isinstance(c, (bool, np.bool_)) for c in cond)
        assert not any(env.info()["stages"]), "no stage may be complete at the start"
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step_target(env.world.current_target())
            assert np.isfinite(obs[STATE]).all()
            assert len(info["stages"]) == len(task.stages)
            assert not terminated
        assert np.isfinite(env.world.data.qpos).all() and np.isfinite(env.world.data.qvel).all()
        # The robot starts where the layout says.
        x, y, yaw, z = env.world.base_pose()
        np.testing.assert_allclose([x, y, yaw], env.layout.robot_start, atol=1e-6)
        assert 0.6 < z < 0.85


def test_stage_names_match_the_paper():
    paper = json.loads(STAGES_JSON.read_text())
    assert set(paper) == set(TASKS)  # all eleven tasks are built
    for name, cls in TASKS.items():
        assert cls.stages == paper[name], name


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_layout_is_a_function_of_the_seed(name):
    from omega0.sim.scene import new_scene

    task = make_task(name)
    a = task.build(new_scene(), np.random.default_rng(7)).to_json()
    b = task.build(new_scene(), np.random.default_rng(7)).to_json()
    c = task.build(new_scene(), np.random.default_rng(8)).to_json()
    assert a == b
    assert a != c


def test_pick_and_place_checker_reads_the_simulation():
    task, layout, world = task_world("pick_and_place", 0)
    assert task.check(world, layout) == [False, False, False]
    basket = world.body_pos("basket")
    world.set_body_pose("apple", basket + np.array([0.0, 0.0, 0.06]))
    world.hold(20)
    assert task.check(world, layout) == [False, False, True]  # in the basket, not held, at rest


def test_closet_checker_needs_the_named_cell():
    from omega0.sim.tasks.common import region_from

    task, layout, world = task_world("arrange_fruit_in_the_closet", 1)
    target = layout.params["target_cell"]
    assert layout.params["row"] in task.instruction(layout) and layout.params["col"] in task.instruction(layout)
    regions = layout.records["closet"]["regions"]
    wrong = next(k for k in regions if k != target and k != layout.params["distractor_cell"])
    for cell, expected in ((wrong, False), (target, True)):
        c, _ = world.region_pose(region_from(regions[cell]))
        floor = c[2] - regions[cell]["half_size"][2]
        world.set_body_pose("apple", [c[0], c[1], floor + 0.045])
        world.hold(20)
        assert task.check(world, layout)[3] is expected, cell


def test_drawer_starts_open_and_closed_checker():
    task, layout, world = task_world("put_apple_and_close_drawer", 2)
    joint = layout.records["drawer"]["joint"]
    assert world.joint_pos(joint) == pytest.approx(layout.params["opening"])
    assert task.check(world, layout)[3] is False
    world.set_joint_pos(joint, 0.0)
    assert task.check(world, layout)[3] is True


def test_fridge_door_opens_outward():
    task, layout, world = task_world("retrieve_from_fridge", 0)
    rec = layout.records["fridge"]
    closed = world.geom_pos(rec["handle_geom"])
    world.set_joint_pos(rec["joint"], 0.8)
    opened = world.geom_pos(rec["handle_geom"])
    assert opened[0] < closed[0] - 0.2  # toward the room (-x), not into the box
    assert task.check(world, layout)[0] is False  # 0.8 rad is not yet "open"
    world.set_joint_pos(rec["joint"], 1.5)
    assert task.check(world, layout)[0] is True


def test_wipe_checker_follows_stain_levels():
    task, layout, world = task_world("wipe_table", 0)
    assert task.check(world, layout)[2] is False
    for st in layout.records["stains"]:
        assert world.stain(st["name"]) == 1.0
    assert str(layout.params["num_marks"]) in task.instruction(layout)


def test_pick_garbage_layout_has_three_heights_and_a_distractor():
    task, layout, world = task_world("pick_garbage", 0)
    zs = sorted(world.body_pos(g["body"])[2] for g in layout.records["garbage"])
    assert zs[1] - zs[0] > 0.15 and zs[2] - zs[1] > 0.15
    assert "apple" in task.instruction(layout)
    # An item dropped into the free-standing bin counts, the distractor spoils the last stage.
    c = world.body_pos("bin")
    for i, g in enumerate(layout.records["garbage"]):
        world.set_body_pose(g["body"], c + np.array([0.0, 0.06 * (i - 1), 0.06]))
    world.hold(30)
    cond = task.check(world, layout)
    assert cond[0] is False and cond[3] is True and cond[4] is True  # not held by the right hand yet
    world.set_body_pose("distractor", c + np.array([0.06, 0.0, 0.12]))
    world.hold(30)
    assert task.check(world, layout)[4] is False


@pytest.mark.parametrize("seed", [0, 5])
def test_omni_picks_the_same_view_for_a_task_name_and_its_instructions(seed):
    """ω-0_Omni chooses its camera per task, by name or by instruction (what training and the
    runtime see): both must agree for every household task."""
    from omega0.models import get_config
    from omega0.sim.scene import new_scene

    cfg = get_config("sim", view_mode="omni")
    for name in sorted(TASKS):
        task = make_task(name)
        instruction = task.instruction(task.build(new_scene(), np.random.default_rng(seed)))
        assert cfg.view_for_task(instruction) == cfg.view_for_task(name), (name, instruction)
