"""Privileged scripted experts: waypoint scripts over the motion planner.

An expert reads the simulator state (object poses, joint positions, what each hand holds),
plans waypoints (walk to a stance, turn, approach, reach with via-points, grasp, transport,
release, push, wipe strokes) and turns them into smooth whole-body reference motion with the
planner's IK and gait. Every control step it hands out the next W=10 reference frames:

    expert.reference(world) -> [WholeBodyTarget] * W   (frame 0 = target of the next step)
    expert.done                                         (the script has run to its end)

A script is a generator of frames; helpers here are generators too (``yield from``). World
state is read lazily, when a helper starts, i.e. about W frames before its frames execute.

Taking over (``takeover=True``, DAgger: omega0.eval.dagger): an expert built mid-episode, from a
state some other driver (a policy) left the robot in. Its planner then starts from the robot as it
is (joints, pelvis height, torso pitch, where the feet stand, the base velocity, both palms held
where they are relative to the body), and the script begins with :meth:`take_over` (stop smoothly,
square the feet, stand up straight, bring the free arms down) instead of :meth:`stand_up`, then
re-plans from the world state: a script that supports it (``supports_takeover``) skips what is
already done. Without ``takeover`` nothing of this runs: a normal episode is unchanged.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator

import numpy as np

from omega0.sim.motion.gait import DT, min_jerk
from omega0.sim.motion.ik import NOMINAL_POSTURE
from omega0.sim.motion.planner import Frame, MotionPlanner, PlannerConfig, ReferenceStream, se2_compose
from omega0.sim.types import WholeBodyTarget

log = logging.getLogger(__name__)

WINDOW = 10  # reference frames handed out per step (the motion codec's window)
DOWN = np.array([0.0, 0.0, -1.0])  # palm facing down: top grasps
REACH_Z = 1.13  # m: highest palm height the standing G1 reaches comfortably in front of it
TAKEOVER_BLEND = 15  # frames over which a taking-over expert's joint targets blend in from the robot's joints


class ExpertFailure(RuntimeError):
    """The script met a state it cannot handle (e.g. a grasp that never closed)."""


class ScriptedExpert:
    """Base class: subclasses implement :meth:`script` with the helpers below."""

    task_name = ""
    # How the reference window becomes the recorded latent through the codec (omega0.sim.episode.expert_action):
    # "encode" (the codec's encoder, as teleoperation goes through SONIC) or "invert" (the decoder inverted
    # from the encoder's latent, MotionCodec.invert_numpy) for a task whose motions the encoder fits poorly.
    latent_source = "encode"
    # Whether script() re-plans from any world state (built with takeover=True mid-episode, it skips what is
    # already done); omega0.eval.dagger refuses a task whose expert does not.
    supports_takeover = False

    def __init__(self, task, world, layout, rng: np.random.Generator, planner_config: PlannerConfig | None = None,
                 stance_jitter: float = 0.0, takeover: bool = False):
        if stance_jitter < 0:
            raise ValueError(f"ScriptedExpert: stance_jitter must be >= 0 (m), got {stance_jitter}")
        self.task = task
        self.world = world
        self.layout = layout
        self.rng = rng
        self.stance_jitter = float(stance_jitter)
        self.takeover = bool(takeover)
        x, y, yaw, z = world.base_pose()
        self.planner = MotionPlanner((x, y, yaw), joints=world.joint_positions(), height=z, config=planner_config)
        self.planner.hand = np.asarray(world.hand_command(), dtype=np.float64).copy()
        script = self._guarded()
        if self.takeover:
            self._plan_from_robot(world)
            script = self._blended(script, np.asarray(world.joint_positions(), dtype=np.float64).copy())
        self.stream = ReferenceStream(self.planner, script)
        self.failure: str | None = None

    # -- the contract ------------------------------------------------------------------
    def reference(self, world) -> list[WholeBodyTarget]:
        self.world = world
        return self.stream.window(WINDOW, actual_pose=world.base_pose()[:3])

    @property
    def done(self) -> bool:
        return self.stream.done

    def script(self) -> Iterator[Frame]:
        raise NotImplementedError

    def _guarded(self) -> Iterator[Frame]:
        try:
            yield from self.script()
        except ExpertFailure as err:
            self.failure = str(err)
            log.info("expert %s gave up: %s", self.task_name, err)
            yield from self.planner.move(palms={"left": None, "right": None}, hand={"left": 0.0, "right": 0.0})

    @staticmethod
    def _blended(frames: Iterator[Frame], q0: np.ndarray, n: int = TAKEOVER_BLEND) -> Iterator[Frame]:
        """The first ``n`` frames' joint targets blended (min-jerk) from the robot's joints ``q0`` to the
        IK's: the IK fills the arms' redundancy (elbow swivel, wrist) from its nominal posture in one
        frame, which from a posture a policy left would be a jump."""
        for i, frame in enumerate(frames, 1):
            if i <= n:
                a = min_jerk(i / (n + 1))
                joints = q0 + a * (np.asarray(frame.target.joints, dtype=np.float64) - q0)
                frame = dataclasses.replace(frame, target=dataclasses.replace(frame.target, joints=joints))
            yield frame

    def _plan_from_robot(self, world) -> None:
        """Start the planner from the robot as it is mid-episode (see the module docstring): the
        torso pitch and the feet as the joints put them, the base velocity of the last step, and
        both palms held where they are in the body frame (the first frames then reproduce the
        current posture instead of jumping to the stand pose)."""
        p = self.planner
        ik = p.ik
        sites = ik.forward(p.q, p.height)  # also poses the IK model at the current joints
        r = ik.data.xmat[ik.torso_body].reshape(3, 3)
        p.torso_pitch = float(np.arctan2(-r[2, 0], r[2, 2]))
        c, s = np.cos(p.pose[2]), np.sin(p.pose[2])
        for side in ("left", "right"):
            f = sites[f"{side}_foot"]
            _, rot = ik.site_pose(p.q, p.height, f"{side}_foot")
            m = rot @ ik.foot_rot0[side].T
            yaw = p.pose[2] + float(np.arctan2(m[1, 0], m[0, 0]))
            p.gait.feet[side] = np.array([p.pose[0] + c * f[0] - s * f[1], p.pose[1] + s * f[0] + c * f[1], yaw])
            p.palms[side] = sites[f"{side}_palm"].copy()
            p.palm_frame[side] = "body"
        vel = np.asarray(world.base_velocity(), dtype=np.float64)
        p.vel, p.yaw_rate = vel[:2].copy(), float(vel[2])

    # -- geometry helpers ------------------------------------------------------------------
    @property
    def stand_height(self) -> float:
        return self.planner.config.stand_height

    @staticmethod
    def stance_for(point, side: str, yaw: float, forward: float = 0.30, lateral: float = 0.14) -> np.ndarray:
        """Base pose (x, y, yaw) that puts a world point at (forward, ±lateral) of the given hand."""
        sgn = 1.0 if side == "left" else -1.0
        return se2_compose(np.array([point[0], point[1], yaw]), np.array([-forward, -sgn * lateral, 0.0]))

    def jittered(self, pose) -> np.ndarray:
        """A base pose moved by U(-j, j) forward and sideways in its own frame (j = ``stance_jitter``).

        Used for the stance a grasp starts from: a teleoperator never stops at the same spot, so
        the arm's reach varies with where the robot stands. With j = 0 (the default) the pose is
        returned unchanged and no random number is drawn.
        """
        pose = np.asarray(pose, dtype=np.float64)
        if self.stance_jitter <= 0:
            return pose
        dx, dy = self.rng.uniform(-self.stance_jitter, self.stance_jitter, size=2)
        return se2_compose(pose, np.array([dx, dy, 0.0]))

    @staticmethod
    def height_for(z: float) -> tuple[float, float]:
        """Pelvis height and torso pitch to reach a palm height z (squat and bend for low targets)."""
        if z >= 0.78:
            return 0.75, 0.0
        a = float(np.clip((0.78 - z) / 0.30, 0.0, 1.0))  # 0.78 m -> stand, 0.48 m -> full squat
        return 0.75 - 0.17 * a, 0.5 * a

    def held(self, side: str) -> str | None:
        return self.world.held_object(side)

    # -- motion helpers (generators) ---------------------------------------------------------
    def stand_up(self):
        """From the World's straight-legged stand pose to the planner's stance."""
        yield from self.planner.move(height=self.stand_height, torso_pitch=0.0, palms={"left": None, "right": None})

    def take_over(self, keep: tuple[str, ...] = ()):
        """The first frames of an expert taking over mid-episode (``takeover=True``), instead of
        :meth:`stand_up`: decelerate within the planner's limits, finish the step and square the
        feet, then in one smooth move stand up straight (stand height, no torso pitch) and bring
        the palms not in ``keep`` (e.g. the hand holding an object stays as it is, carried) to
        where the relaxed arm holds them, and free them."""
        p, cfg = self.planner, self.planner.config
        while np.hypot(*p.vel) > 1e-3 or abs(p.yaw_rate) > 1e-3:
            vel = p.vel - np.clip(p.vel, -cfg.accel * DT, cfg.accel * DT)
            w = p.yaw_rate - float(np.clip(p.yaw_rate, -cfg.yaw_accel * DT, cfg.yaw_accel * DT))
            yield p.emit(vel, w)
        yield from p.stand(0, settle=True)
        free = [s for s in ("left", "right") if s not in keep]
        rest = p.ik.forward(NOMINAL_POSTURE, self.stand_height)
        pose = p.corrected_pose()
        c, s = np.cos(pose[2]), np.sin(pose[2])
        palms, up, via = {}, {}, {}
        for side in free:
            r = rest[f"{side}_palm"]
            palms[side] = np.array([pose[0] + c * r[0] - s * r[1], pose[1] + s * r[0] + c * r[1], r[2]])
            now = p.palm_world(side)
            if np.linalg.norm(now - palms[side]) > 0.05:  # away from rest: straight up first, clear of what is
                up[side] = now + np.array([0.0, 0.0, 0.08])  # under the hand, then back and down
                via[side] = np.array([*palms[side][:2], up[side][2]])
        if up:
            yield from p.move(palms=up, hand={side: 0.0 for side in free})
        yield from p.move(palms=palms, via=via, height=self.stand_height, torso_pitch=0.0,
                          hand={side: 0.0 for side in free})
        yield from p.move(palms={side: None for side in free}, frames=4)

    def walk_to(self, pose, carry: tuple[str, ...] = (), back: float = 0.0):
        """Walk to a base pose; ``back`` first steps that far straight back (clear of furniture)."""
        for side in carry:
            self.planner.carry(side)
        if back > 0:
            yield from self.planner.walk_to(se2_compose(self.planner.corrected_pose(), np.array([-back, 0.0, 0.0])))
        yield from self.planner.walk_to(pose)

    def poll(self, predicate, frames: int, hold: int = 0):
        """Hold still until predicate() (read at generation time) is true, at most ``frames``
        frames; returns whether it became true (``ok = yield from self.poll(...)``)."""
        for _ in range(frames):
            if predicate():
                yield from self.planner.stand(hold)
                return True
            yield self.planner.emit(np.zeros(2), 0.0, sway=False)
        return False

    def wait_until(self, predicate, frames: int, what: str, hold: int = 0):
        """Like :meth:`poll`, but the script fails if the predicate stays false."""
        if not (yield from self.poll(predicate, frames, hold)):
            raise ExpertFailure(f"timed out waiting until {what}")

    def servo(self, side: str, target, tolerance: float = 0.004, settle: int = WINDOW + 2):
        """Wait until the world has caught up, then cancel the palm's measured tracking error.

        Reference frames are made ~W steps ahead, so the palm is read after ``settle`` frames;
        one correction step moves the target by the measured error (IK residual or, through the
        latent controller, its tracking error).
        """
        target = np.asarray(target, dtype=np.float64)
        yield from self.planner.stand(settle)
        err = self.world.palm_pos(side) - target
        if np.linalg.norm(err) > tolerance:
            yield from self.planner.move(palms={side: self.planner.palms[side] - err}, frames=8)

    def grasp_top(self, side: str, body: str, point_fn, clearance: float = 0.025, approach: float = 0.08,
                  lift: float = 0.12, back: float = 0.12, ahead: float = -0.03, attempts: int = 3,
                  moved_tolerance: float = 0.015):
        """Top-down grasp: raise the hand behind the object, over it, down to ``clearance`` above
        its top, close, lift. point_fn() -> world point of the object's top (read when needed).

        The raise-and-over path keeps the open fingers (which point forward, past the palm) from
        sweeping into the object or its neighbours on the way. The palm site stops ``ahead`` of the
        top along the heading (negative: behind it): the Dex3 thumb hangs ~6-8 cm below the palm,
        ~3-4 cm behind the palm site, so with the site ~3 cm behind the top the thumb passes behind
        the object and the fingers close over it.

        If the descending hand pushed the object more than ``moved_tolerance`` away, or the grasp
        does not close, the hand rises, re-reads the object and tries again (``attempts`` in all),
        as a teleoperator would.
        """
        yaw = self.planner.corrected_pose()[2]
        fwd = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        top = np.asarray(point_fn(), dtype=np.float64) + ahead * fwd
        h, pitch = self.height_for(top[2])
        # High objects: keep the raise within the arm's reach (~1.13 m palm height standing).
        approach = max(min(approach, REACH_Z - 0.04 - top[2]), clearance + 0.03)
        behind = top - back * fwd + np.array([0.0, 0.0, approach + 0.04])
        rise = self.planner.palm_world(side)
        rise[2] = max(rise[2], behind[2])  # first up beside the body, then forward at that height
        yield from self.planner.move(palms={side: behind}, via={side: rise}, normals={side: DOWN}, height=h,
                                     torso_pitch=pitch, hand={side: 0.0})
        for attempt in range(attempts):
            last = attempt == attempts - 1
            if attempt:  # straight up first, clear of the object, then over it again
                above = self.planner.palm_world(side) + np.array([0.0, 0.0, approach])
                yield from self.planner.move(palms={side: above})
            yield from self.planner.move(palms={side: top + np.array([0.0, 0.0, approach])})
            top = np.asarray(point_fn(), dtype=np.float64) + ahead * fwd  # re-read: the object may have settled
            yield from self.planner.move(palms={side: top + np.array([0.0, 0.0, clearance])})
            yield from self.servo(side, top + np.array([0.0, 0.0, clearance]))
            now = np.asarray(point_fn(), dtype=np.float64) + ahead * fwd
            if np.linalg.norm((now - top)[:2]) > moved_tolerance and not last:
                log.info("expert %s: %s moved %.3f m under the hand; trying again", self.task_name, body,
                         float(np.linalg.norm((now - top)[:2])))
                top = now
                continue
            # Close at once: a slowly closing thumb would push the object away before the weld.
            yield from self.planner.set_hand(side, 1.0, frames=4)
            if (yield from self.poll(lambda: self.held(side) == body, 30)):
                yield from self.planner.move(palms={side: top + np.array([0.0, 0.0, clearance + lift])})
                return
            if last:
                break
            log.info("expert %s: the %s hand missed %s; trying again", self.task_name, side, body)
            yield from self.planner.set_hand(side, 0.0, frames=4)
            top = np.asarray(point_fn(), dtype=np.float64) + ahead * fwd
        raise ExpertFailure(f"timed out waiting until the {side} hand holds {body}")

    def release_over(self, side: str, point, drop: float = 0.0, via=None, body: str | None = None,
                     lift_after: float = 0.10, tolerance: float = 0.01):
        """Carry the held object over a world point, lower by ``drop``, open the hand, retract.

        With ``body`` (the held object), ``point`` is where the OBJECT's centre should be (a point,
        or a callable giving it, re-read before the drop when the target moves, e.g. a carried
        bin): the object's offset from the palm (fixed by the weld) is read from the world and
        undone, and once the world has caught up the object's measured error is cancelled in one
        correction step (as :meth:`servo` does for a palm).
        """
        if callable(point):
            goal = point
        else:
            fixed = np.asarray(point, dtype=np.float64)

            def goal():
                return fixed

        point = np.asarray(goal(), dtype=np.float64)
        if body is not None:
            if self.held(side) != body:
                raise ExpertFailure(f"the {side} hand lost {body} before placing it")
            point = point - (self.world.body_pos(body) - self.world.palm_pos(side))
        h, pitch = self.height_for(point[2])
        yield from self.planner.move(palms={side: point}, normals={side: DOWN}, height=h, torso_pitch=pitch,
                                     via={side: via} if via is not None else None)
        if drop:
            yield from self.planner.move(palms={side: point - np.array([0.0, 0.0, drop])})
        if body is not None:
            yield from self.planner.stand(WINDOW + 2)
            err = self.world.body_pos(body) - (np.asarray(goal(), dtype=np.float64) - np.array([0.0, 0.0, drop]))
            if np.linalg.norm(err) > tolerance:
                yield from self.planner.move(palms={side: self.planner.palms[side] - err}, frames=8)
        yield from self.planner.set_hand(side, 0.0, frames=4)
        yield from self.wait_until(lambda: self.held(side) is None, 20, f"the {side} hand released")
        yield from self.planner.stand(6)
        if lift_after:
            yield from self.planner.move(palms={side: self.planner.palm_world(side) + np.array([0.0, 0.0, lift_after])})

    def scrub(self, side: str, a, b, stain: str, speed: float, pairs: int = 3, shift: float = 0.015):
        """Wipe strokes with the palm (already at ``a``): a -> b -> a at ``speed`` m/s, each pair shifted
        along x by ``shift``, until ``stain`` is clean or ``pairs`` stroke pairs are done."""
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        frames = int(np.ceil(float(np.linalg.norm(b - a)) / speed * 30))
        for k in range(pairs):
            dx = np.array([(k - 1) * shift, 0.0, 0.0])
            for p in (b, a):
                yield from self.planner.move(palms={side: p + dx}, frames=frames)
            if self.world.stain(stain) <= 0.0:
                break

    def relax(self, sides=("left", "right")):
        yield from self.planner.move(palms={s: None for s in sides}, normals={s: None for s in sides},
                                     height=self.stand_height, torso_pitch=0.0)
