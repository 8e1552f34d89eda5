"""World: kinematic execution within limits, feet on the floor, weld grasp and release, physics."""

import numpy as np
import pytest

from omega0.sim import robot as R
from omega0.sim import scene as S
from omega0.sim.types import WholeBodyTarget
from omega0.sim.world import World

J = R.BODY_JOINTS


@pytest.fixture(scope="module")
def world():
    spec = S.new_scene()
    S.add_table(spec, "table", (0.75, 0.0), height=0.75)
    S.add_basket(spec, "basket", (0.45, -0.6))
    S.add_item(spec, "apple", "apple", (0.6, 0.15, 0.79))
    S.add_drawer(spec, "drawer", (0.0, 1.5), yaw=-np.pi / 2)
    S.add_stain(spec, "spot", (0.8, 0.1, 0.75))
    w = World(spec)
    yield w
    w.close()


def reach_pose() -> np.ndarray:
    j = R.STAND_JOINTS.copy()
    j[J.index("right_shoulder_pitch_joint")] = -0.6
    j[J.index("right_elbow_joint")] = 0.4
    return j


def test_build_and_stand(world):
    world.reset()
    assert world.model.nq >= 50 and world.robot_state().shape == (49,)
    assert world.proprio().shape == (33,)
    np.testing.assert_allclose(world.feet_height(), 0.0, atol=1e-9)
    x, y, yaw, z = world.base_pose()
    assert (x, y, yaw) == (0.0, 0.0, 0.0)
    assert z == pytest.approx(R.STAND_HEIGHT, abs=0.01)
    assert np.all(np.isfinite(world.robot_state()))
    # the 6-D pelvis rotation of a level, zero-yaw pelvis: first two columns of the identity
    np.testing.assert_allclose(world.robot_state()[-6:], [1, 0, 0, 0, 1, 0], atol=1e-6)
    # the apple settled on the table
    assert world.body_pos("apple")[2] == pytest.approx(0.79, abs=0.01)
    assert world.touching("apple", "table") and not world.touching("apple", "basket")


def test_joint_position_and_speed_limits(world):
    world.reset()
    lo, hi = world.idx.body_range[:, 0], world.idx.body_range[:, 1]
    wild = np.where(np.arange(29) % 2 == 0, hi + 1.0, lo - 1.0)
    target = WholeBodyTarget(wild, np.zeros(2), 0.0, 0.8, np.zeros(2))
    prev = world.joint_positions()
    for _ in range(40):
        world.apply_target(target)
        q = world.joint_positions()
        assert np.all(np.abs(q - prev) <= R.BODY_VELOCITY_LIMITS * world.dt + 1e-9)
        assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
        np.testing.assert_allclose(world.feet_height().min(), 0.0, atol=1e-9)
        prev = q
    np.testing.assert_allclose(world.joint_positions(), np.clip(wild, lo, hi), atol=1e-9)


def test_base_integration_and_feet_on_floor(world, rng):
    world.reset()
    tgt = WholeBodyTarget(R.STAND_JOINTS, np.array([0.3, 0.0]), 0.5, 0.79, np.zeros(2))
    for _ in range(30):
        world.apply_target(tgt)
    x, y, yaw, z = world.base_pose()
    assert yaw == pytest.approx(0.5, abs=1e-9)  # 1 s at 0.5 rad/s
    assert np.hypot(x, y) == pytest.approx(0.3 * 2 * np.sin(0.25) / 0.5, abs=1e-4)  # chord of the arc (midpoint rule)
    # a squat: bent knees lower the pelvis, the feet stay on the floor
    j = R.STAND_JOINTS.copy()
    for side in ("left", "right"):
        j[J.index(f"{side}_hip_pitch_joint")] = -0.6
        j[J.index(f"{side}_knee_joint")] = 1.2
        j[J.index(f"{side}_ankle_pitch_joint")] = -0.6
    for _ in range(30):
        world.apply_target(tgt.replace(joints=j, base_velocity=np.zeros(2), yaw_rate=0.0))
    np.testing.assert_allclose(world.feet_height(), 0.0, atol=1e-6)
    assert world.base_pose()[3] < z - 0.05
    # random leg poses: the lowest foot always rests on the floor
    for _ in range(5):
        jr = j + rng.uniform(-0.3, 0.3, size=29)
        world.apply_target(tgt.replace(joints=jr))
        assert world.feet_height().min() == pytest.approx(0.0, abs=1e-9)


def test_grasp_weld_carry_release_into_basket(world):
    world.reset(joints=reach_pose())
    palm = world.palm_pos("right")
    world.set_body_pose("apple", palm + np.array([0.0, 0.0, -0.03]))
    hold = world.current_target(np.array([0.0, 1.0]))
    world.apply_target(hold)
    assert world.held_object("right") == "apple"
    assert world.held_object("left") is None
    # carry: walk 0.3 m to the right (-y) and 0.3 m back; the apple rides with the palm
    offset = world.body_pos("apple") - world.palm_pos("right")
    walk = hold.replace(base_velocity=np.array([0.0, -0.3]))
    for _ in range(30):
        world.apply_target(walk)
    np.testing.assert_allclose(world.body_pos("apple") - world.palm_pos("right"), offset, atol=0.01)
    basket = S.Region("basket_inside", (0.0, 0.0, 0.13), (0.17, 0.13, 0.13), body="basket")
    # place the palm over the basket (move the base so the palm is above its center)
    c, _ = world.region_pose(basket)
    delta = c[:2] - world.palm_pos("right")[:2]
    for _ in range(30):
        world.apply_target(hold.replace(base_velocity=delta / 1.0))
    assert np.linalg.norm(world.palm_pos("right")[:2] - c[:2]) < 0.02
    world.apply_target(hold.replace(hand=np.zeros(2)))
    assert world.held_object("right") is None
    world.hold(45, hand=np.zeros(2))
    assert world.in_region(basket, world.body_pos("apple")), world.body_pos("apple")


def test_closed_hand_far_from_objects_grasps_nothing(world):
    world.reset()
    world.apply_target(world.current_target(np.array([1.0, 1.0])))
    assert world.held_object("left") is None and world.held_object("right") is None


def test_set_joint_pos_refuses_every_robot_joint(world):
    """A joint is the robot's when its body is: the free base joint too, whatever its id."""
    m = world.model
    robot_joints = [m.joint(j).name for j in range(m.njnt) if m.jnt_bodyid[j] in world.idx.robot_bodies]
    assert R.BASE_JOINT in robot_joints and len(robot_joints) == 1 + len(R.BODY_JOINTS) + len(R.HAND_JOINTS)
    qpos = world.data.qpos.copy()
    for name in robot_joints:
        with pytest.raises(ValueError, match="is a robot joint"):
            world.set_joint_pos(name, 0.1)
    np.testing.assert_array_equal(world.data.qpos, qpos)
    opening = world.joint_pos("drawer_slide")
    world.set_joint_pos("drawer_slide", 0.05)  # a scene joint
    assert world.joint_pos("drawer_slide") == 0.05
    world.set_joint_pos("drawer_slide", opening)


def test_snapshot_restore_and_determinism(world):
    world.reset(joints=reach_pose())
    world.set_body_pose("apple", world.palm_pos("right") - [0.0, 0.0, 0.03])
    tgt = WholeBodyTarget(reach_pose(), np.array([0.4, 0.1]), 0.2, 0.79, np.array([0.0, 1.0]))
    world.apply_target(tgt)
    assert world.held_object("right") == "apple"
    snap = world.snapshot()
    runs = []
    for _ in range(2):
        world.restore(snap)
        assert world.held_object("right") == "apple"
        for k in range(10):
            world.apply_target(tgt if k < 5 else tgt.replace(hand=np.zeros(2)))  # carry, then let go
        runs.append((world.robot_state(), world.body_pos("apple"), world.base_pose(), world.held_object("right")))
    a, b = runs
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2] and a[3] is None and b[3] is None


@pytest.fixture(scope="module")
def kitchen():
    spec = S.new_scene()
    S.add_drawer(spec, "drawer", (1.0, -0.2), height=1.082)  # handle at the reach pose's palm height
    S.add_appliance(spec, "fridge", "fridge", (1.0, 1.2))
    w = World(spec)
    yield w
    w.close()


def _stand_at(world, geom: str) -> WholeBodyTarget:
    """Reset with the right palm 3 cm in front of ``geom`` (reach pose); returns a hold target."""
    j = reach_pose()
    world.reset(joints=j)
    palm, handle = world.palm_pos("right"), world.geom_pos(geom)
    world.reset(base=(handle[0] - palm[0] - 0.03, handle[1] - palm[1], 0.0), joints=j)
    return world.current_target(np.zeros(2))


def test_drawer_pulled_by_welded_handle_then_pushed_shut(kitchen):
    w = kitchen
    hold = _stand_at(w, "drawer_handle")
    w.apply_target(hold.replace(hand=np.array([0.0, 1.0])))
    assert w.held_object("right") == "drawer"
    for _ in range(30):  # walk back 0.25 m holding the handle
        w.apply_target(hold.replace(hand=np.array([0.0, 1.0]), base_velocity=np.array([-0.25, 0.0])))
    opened = w.joint_pos("drawer_slide")
    assert opened == pytest.approx(0.25, abs=0.03)
    w.apply_target(hold)  # open the hand: released
    assert w.held_object("right") is None
    for _ in range(15):  # back off, then walk in: the hand pushes the drawer shut (to its joint limit)
        w.apply_target(hold.replace(base_velocity=np.array([-0.3, 0.0])))
    for _ in range(60):
        w.apply_target(hold.replace(base_velocity=np.array([0.25, 0.0])))
    assert w.joint_pos("drawer_slide") < 0.03


def test_fridge_door_opened_by_welded_handle(kitchen):
    w = kitchen
    hold = _stand_at(w, "fridge_handle")
    assert w.joint_pos("fridge_hinge") == pytest.approx(0.0, abs=0.02)
    w.apply_target(hold.replace(hand=np.array([0.0, 1.0])))
    assert w.held_object("right") == "fridge_door"
    for _ in range(30):
        w.apply_target(hold.replace(hand=np.array([0.0, 1.0]), base_velocity=np.array([-0.2, 0.0])))
    assert w.joint_pos("fridge_hinge") > 0.25


def test_wiping_a_stain_with_a_held_cloth():
    spec = S.new_scene()
    S.add_item(spec, "cloth", "cloth", (0.5, 1.0, 0.01))
    stain = S.add_stain(spec, "spot", (2.0, 2.0, 0.0))
    w = World(spec)
    try:
        w.reset(joints=reach_pose())
        w.set_body_pose("cloth", w.palm_pos("right") - [0.0, 0.0, 0.03])
        hold = w.current_target(np.array([0.0, 1.0]))
        w.apply_target(hold)
        assert w.held_object("right") == "cloth"
        # slide the stain under the held cloth (a world-body geom: its model position is its place)
        g = w.model.geom(stain.geom).id
        w.model.geom_pos[g] = w.body_pos("cloth") - [0.0, 0.0, 0.01]
        alpha0 = float(w.model.geom_rgba[g, 3])
        w.hold(5, hand=np.array([0.0, 1.0]))  # resting on it does not wipe
        assert w.stain("spot") == 1.0
        for _ in range(3):  # wiping motion: back and forth over the stain
            w.apply_target(hold.replace(base_velocity=np.array([0.0, 0.3])))
            w.apply_target(hold.replace(base_velocity=np.array([0.0, -0.3])))
        assert 0.0 < w.stain("spot") < 1.0
        assert w.model.geom_rgba[g, 3] == pytest.approx(w.stain("spot") * alpha0)
        for _ in range(10):
            w.apply_target(hold.replace(base_velocity=np.array([0.0, 0.3])))
            w.apply_target(hold.replace(base_velocity=np.array([0.0, -0.3])))
        assert w.stain("spot") == 0.0 and w.model.geom_rgba[g, 3] == 0.0
        w.reset()
        assert w.stain("spot") == 1.0  # reset makes it dirty again
        with pytest.raises(KeyError, match="no stain"):
            w.stain("nope")
    finally:
        w.close()


def test_set_robot_state_roundtrip(world):
    world.reset(base=(0.1, -0.2, 0.0), joints=reach_pose())
    for _ in range(5):
        world.apply_target(world.current_target(np.array([1.0, 0.3])).replace(yaw_rate=1.0))
    state = world.robot_state()
    world.reset(base=(0.1, -0.2, 0.0))
    world.set_robot_state(state)
    np.testing.assert_allclose(world.robot_state(), state, atol=1e-6)
    assert world.feet_height().min() == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="expected"):
        world.set_robot_state(np.zeros(47))


@pytest.mark.slow
def test_lowpoly_cache_and_license(tmp_path, monkeypatch):
    from omega0.sim import assets

    meshes = assets.lowpoly_meshes()
    total = sum(f.shape[0] for _, f in meshes.values())
    assert len(meshes) == len(list((assets.g1_dir() / "assets").glob("*.STL")))
    assert total < 25_000  # from ~720k in the package
    for v, f in meshes.values():
        assert f.min() >= 0 and f.max() < v.shape[0] and np.all(np.isfinite(v))
    cache = assets.lowpoly_cache_dir()
    assert "Unitree" in (cache / "LICENSE.unitree_g1").read_text()
    assert "BSD" in assets.notice_text() or "Redistribution" in assets.notice_text()
    # a corrupt cache file is rebuilt, not trusted (on two small meshes, to stay fast)
    monkeypatch.setenv("OMEGA0_CACHE", str(tmp_path))
    files = sorted((assets.g1_dir() / "assets").glob("*.STL"), key=lambda p: p.stat().st_size)[-8:-6]
    monkeypatch.setattr(assets, "_mesh_files", lambda: files)
    small = assets.LowPolyConfig(max_faces=150, min_faces=100, head_faces=150)
    path = assets.lowpoly_cache_dir(small) / "meshes.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    rebuilt = assets.lowpoly_meshes(small)
    assert set(rebuilt) == {f.stem for f in files}
    for f in files:  # both decimated to about the target
        assert rebuilt[f.stem][1].shape[0] <= 1.5 * 150 < assets.read_stl(f)[1].shape[0]
    with np.load(path) as z:
        assert len(z["names"]) == len(rebuilt)


def test_scene_primitives_regions_and_physics():
    spec = S.new_scene()
    shelf = S.add_shelf(spec, "closet", (1.5, 0.0), yaw=0.3)  # open side along its frame's -x: toward the robot
    bed = S.add_bed(spec, "bed", (-1.5, 1.5))
    washer = S.add_appliance(spec, "washer", "washer", (-1.5, -1.5))
    bin_ = S.add_bin(spec, "bin", (0.0, -1.5), size=(0.3, 0.3), height=0.35)
    carry = S.add_basket(spec, "carry_bin", (0.8, -1.5), size=(0.2, 0.16), height=0.12, free=True)
    tools = [S.add_tool(spec, n, n, (0.3 * i - 0.6, 1.2, 0.05)) for i, n in enumerate(("brush", "mop", "cloth"))]
    cell = shelf.regions["closet_top_left"]
    assert set(shelf.regions) == {f"closet_{r}_{c}" for r in ("bottom", "middle", "top") for c in ("left", "right")}
    items = [S.add_item(spec, f"{k}_1", k, (0.0, 3.0 + 0.2 * i, 0.1)) for i, k in enumerate(S.item_kinds())]
    w = World(spec)
    try:
        assert set(w.graspable) >= {"brush", "mop", "cloth", "washer_door", "carry_bin"} | {it.body for it in items}
        assert "bin" not in w.graspable and carry.regions["inside"].body == "carry_bin"
        assert w.joint_pos(washer.joint) == 0.0 and washer.joint_range[1] > 1.0
        # drop an apple into a shelf cell, an orange onto the bed, a can into the bin: they stay there
        for name, region in (("apple_1", cell), ("orange_1", bed.top), ("can_1", bin_.regions["inside"])):
            c, _ = w.region_pose(region)
            w.set_body_pose(name, c + [0.0, 0.0, 0.02])
        w.hold(30)
        assert w.in_region(cell, w.body_pos("apple_1"))
        assert w.in_region(bed.top, w.body_pos("orange_1"))
        assert w.in_region(bin_.regions["inside"], w.body_pos("can_1"))
        assert not w.in_region(cell, w.body_pos("pear_1"))
        # the "left" cell is on the left as seen from the front of the closet (+y when it faces -x)
        c_left, _ = w.region_pose(cell)
        c_right, _ = w.region_pose(shelf.regions["closet_top_right"])
        front = -w.body_mat("closet")[:, 0]  # the closet's open side points along its -x
        left_dir = np.cross([0.0, 0.0, 1.0], -front)  # viewer looking along -front
        assert (c_left - c_right) @ left_dir > 0
        # nothing fell through the floor (body origins may sit on it: the mop's is at its head's bottom)
        for it in items + tools:
            assert w.body_pos(it.body)[2] > -0.005
        with pytest.raises(ValueError, match="already given"):
            World(spec)
    finally:
        w.close()


def test_grasp_breaks_when_pulled_past_the_drawer_stop(kitchen):
    w = kitchen
    hold = _stand_at(w, "drawer_handle")
    closed = hold.replace(hand=np.array([0.0, 1.0]))
    w.apply_target(closed)
    assert w.held_object("right") == "drawer"
    for _ in range(80):  # walk back 0.67 m: the drawer stops at 0.3 m, the hand lets go
        w.apply_target(closed.replace(base_velocity=np.array([-0.25, 0.0])))
        if w.held_object("right") is None:
            break
    assert w.held_object("right") is None
    assert w.joint_pos("drawer_slide") == pytest.approx(0.3, abs=0.02)
    # still closed: no re-grasp of something out of reach, and the hand command remains closed
    w.apply_target(closed)
    assert w.held_object("right") is None and w.hand_command()[1] == 1.0
