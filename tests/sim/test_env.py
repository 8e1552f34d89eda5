"""HouseholdEnv: reset determinism, observation keys, latched stages, truncation, controller path, video."""

from dataclasses import dataclass, field

import numpy as np
import pytest

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE, TASK
from omega0.sim import robot as R
from omega0.sim import scene as S
from omega0.sim.env import HouseholdEnv, render_video
from omega0.sim.types import WholeBodyTarget


@dataclass
class _Layout:
    robot_start: tuple
    apple: tuple
    params: dict = field(default_factory=dict)


class AppleTask:
    """A small task of the tests' own: lift the apple, then put it in the basket."""

    name = "test_apple"
    stages = ["lift the apple", "apple in the basket"]
    time_limit_s = 0.5

    def build(self, spec, rng):
        S.add_table(spec, "table", (0.75, 0.0))
        self.basket = S.add_basket(spec, "basket", (0.45, -0.6))
        apple = (0.6 + rng.uniform(-0.05, 0.05), 0.15 + rng.uniform(-0.05, 0.05), 0.79)
        S.add_item(spec, "apple", "apple", apple)
        return _Layout(robot_start=(rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)),
                       apple=apple)

    def instruction(self, layout):
        return "put the apple in the basket"

    def check(self, world, layout):
        z = world.body_pos("apple")[2]
        return [bool(z > 0.85), world.in_region(self.basket.regions["inside"], world.body_pos("apple"))]


def test_reset_determinism_and_obs():
    env = HouseholdEnv(task=AppleTask())
    try:
        a = env.reset(seed=3)
        lay_a, pose_a = env.layout, env.world.base_pose()
        b = env.reset(seed=3)
        assert env.layout == lay_a and env.world.base_pose() == pose_a
        for k in (IMAGE_EGO, IMAGE_EXO, DEPTH_EXO, STATE):
            np.testing.assert_array_equal(a[k], b[k])
        assert a[IMAGE_EGO].shape == (96, 96, 3) and a[IMAGE_EGO].dtype == np.uint8
        assert a[DEPTH_EXO].shape == (96, 96) and a[DEPTH_EXO].dtype == np.uint16
        assert a[STATE].shape == (49,) and a[STATE].dtype == np.float32
        assert a[TASK] == "put the apple in the basket"
        env.reset(seed=4)
        assert env.layout != lay_a
    finally:
        env.close()
    # two separate envs, same seed, same targets: bit-identical trajectories (objects included)
    runs = []
    for _ in range(2):
        e = HouseholdEnv(task=AppleTask(), render=False)
        e.reset(seed=11)
        t = e.world.current_target(np.array([0.0, 1.0])).replace(base_velocity=np.array([0.3, 0.1]), yaw_rate=0.4)
        for _ in range(10):
            obs, *_ = e.step_target(t)
        runs.append((obs[STATE], e.world.body_pos("apple"), e.world.data.qpos.copy()))
        e.close()
    for x, y in zip(*runs, strict=False):
        np.testing.assert_array_equal(x, y)


def test_stages_latch_and_truncation():
    env = HouseholdEnv(task=AppleTask(), render=False)
    try:
        obs = env.reset(seed=0)
        assert set(obs) == {STATE, TASK}
        w = env.world
        # lift the apple by hand: put it in the palm, close, raise the arm a little
        j = R.STAND_JOINTS.copy()
        j[R.BODY_JOINTS.index("right_shoulder_pitch_joint")] = -0.6
        j[R.BODY_JOINTS.index("right_elbow_joint")] = 0.4
        tgt = WholeBodyTarget(j, np.zeros(2), 0.0, 0.79, np.array([0.0, 1.0]))
        for _ in range(6):
            env.step_target(tgt.replace(hand=np.zeros(2)))
        w.set_body_pose("apple", w.palm_pos("right") - [0, 0, 0.03])
        _, reward, term, trunc, info = env.step_target(tgt)
        assert w.held_object("right") == "apple" and w.body_pos("apple")[2] > 0.85
        assert info["stages"] == [1, 0] and reward == 1.0 and not term
        # drop it on the floor: stage 1 stays latched (latched, not current)
        w.set_body_pose("apple", (2.0, 2.0, 0.05))
        _, reward, term, trunc, info = env.step_target(tgt.replace(hand=np.zeros(2)))
        assert info["stages"] == [1, 0] and reward == 0.0
        steps = info["steps"]
        while not trunc:
            _, _, term, trunc, info = env.step_target(tgt.replace(hand=np.zeros(2)))
            steps += 1
        assert steps == env.max_steps == 15 and not term
    finally:
        env.close()


class _DoorLikeTask(AppleTask):
    """Stage 1 is true at reset (like a door that starts closed), stage 2 as AppleTask's."""

    name = "test_door_like"

    def check(self, world, layout):
        return [bool(world.body_pos("apple")[0] < 1.0), super().check(world, layout)[1]]


def test_later_stage_latches_without_earlier_and_true_at_reset_needs_a_rising_edge():
    env = HouseholdEnv(task=_DoorLikeTask(), render=False)
    try:
        env.reset(seed=0)
        w = env.world
        hold = w.current_target(np.zeros(2))
        _, _, _, _, info = env.step_target(hold)
        assert info["stages"] == [0, 0]  # stage 1's condition holds since reset: not achieved yet
        # the apple lands in the basket without being lifted: stage 2 counts (score is not a prefix)
        w.set_body_pose("apple", w.region_pose(env.task.basket.regions["inside"])[0])
        for _ in range(3):
            _, _, _, _, info = env.step_target(hold)
        assert info["stages"] == [0, 1]
        # stage 1's condition becomes false, then true again: now it latches
        w.set_body_pose("apple", (2.0, 2.0, 0.05))
        env.step_target(hold)
        w.set_body_pose("apple", (0.6, 0.15, 0.85))
        _, _, term, _, info = env.step_target(hold)
        assert info["stages"][0] == 1
    finally:
        env.close()


class _FakeController:
    """Controller contract stand-in: decodes 'latent' as a joint offset on the standing pose."""

    def __init__(self):
        self.world = None
        self.calls = 0

    def reset(self, initial_state=None):
        return self.world.robot_state()

    def step(self, latent, hand):
        self.calls += 1
        j = R.STAND_JOINTS + 0.01 * latent[:29]
        self.world.apply_target(WholeBodyTarget(j, latent[29:31] * 0.1, 0.0, 0.79, hand))
        return self.world.robot_state()


def test_step_action66_through_controller(tmp_path):
    ctrl = _FakeController()
    env = HouseholdEnv(task=AppleTask(), controller=ctrl, views=(IMAGE_EGO,))
    try:
        obs = env.reset(seed=1)
        frames = [obs]
        for _ in range(4):
            obs, *_ = env.step(np.ones(66, np.float32))
            frames.append(obs)
        assert ctrl.calls == 4 and ctrl.world is env.world
        assert set(obs) == {IMAGE_EGO, STATE, TASK}
        assert np.all(np.isfinite(obs[STATE]))
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(65))
        with pytest.raises(ValueError, match="not finite"):
            env.step(np.full(66, np.nan))
        path = render_video(tmp_path / "trial.mp4", frames)
        import av

        with av.open(str(path)) as c:
            assert sum(1 for _ in c.decode(video=0)) == len(frames)
    finally:
        env.close()


def test_presets_and_registered_task_errors():
    from omega0.sim.env import get_env_config

    env = HouseholdEnv(task=AppleTask(), config="tiny")
    try:
        obs = env.reset(seed=0)
        assert obs[IMAGE_EXO].shape == (32, 32, 3) and obs[DEPTH_EXO].shape == (32, 32)
        with pytest.raises(RuntimeError, match="reset"):
            HouseholdEnv(task=AppleTask()).step_target(env.world.current_target())
    finally:
        env.close()
    with pytest.raises(KeyError, match="did you mean 'tiny'"):
        get_env_config("tiyn")
    with pytest.raises(KeyError, match="unknown view"):
        HouseholdEnv(task=AppleTask(), views=("observation.images.wrist",))


def test_lazy_images_are_the_eager_pixels_rendered_only_when_read():
    """`lazy_images=True`: the same keys and pixels as eager rendering, one render pass per group
    read (ego alone; exo RGB with exo depth), and an image read after the env stepped on raises."""
    eager, lazy = HouseholdEnv(task=AppleTask()), HouseholdEnv(task=AppleTask(), lazy_images=True)
    try:
        want, obs = eager.reset(seed=5), lazy.reset(seed=5)
        assert list(obs) == list(want) and len(obs) == len(want) and IMAGE_EXO in obs
        calls = []
        render = lazy.world.render
        lazy.world.render = lambda views: calls.append(tuple(views)) or render(views)
        np.testing.assert_array_equal(obs[STATE], want[STATE])
        assert obs[TASK] == want[TASK] and calls == []
        for key in (IMAGE_EGO, IMAGE_EGO, DEPTH_EXO, IMAGE_EXO):
            np.testing.assert_array_equal(obs[key], want[key])
        assert calls == [(IMAGE_EGO,), (IMAGE_EXO, DEPTH_EXO)]
        t = lazy.world.current_target(np.array([0.0, 0.0]))
        eager.step_target(t)
        nxt, *_ = lazy.step_target(t)
        np.testing.assert_array_equal(obs[IMAGE_EGO], want[IMAGE_EGO])  # read before: kept
        stale = lazy.reset(seed=5)
        lazy.step_target(lazy.world.current_target(np.array([0.0, 0.0])))
        for o in (nxt, stale):
            with pytest.raises(RuntimeError, match="read after the env stepped on"):
                o[IMAGE_EGO]
        with pytest.raises(KeyError):
            obs["observation.images.nope"]
    finally:
        eager.close()
        lazy.close()
