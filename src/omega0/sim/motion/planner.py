"""Reference-motion generation: base planning + stepping gait + whole-body IK -> 30 Hz frames.

:class:`MotionPlanner` keeps a *planned* robot state (base pose in the world, pelvis height,
joints, palm targets, hand commands) and turns per-frame intents (a base velocity, palm
targets in the world, a torso pitch, hand commands) into :class:`WholeBodyTarget` frames:

  intent ──► integrate planned base pose (exactly as the World does: yaw, then x/y in the
             new heading) ──► gait tick (stance foot fixed in the world, swing foot arcs)
         ──► feet + palms into the heading frame of the planned base ──► IK ──► frame

The frames are a stream; :class:`ReferenceStream` buffers W of them ahead so an expert can
hand out the next W frames every control step (the first is the next step's target).

Drift: when the robot is driven through a learned controller, its base does not follow the
plan exactly. ``set_drift(actual_pose)`` records the offset between the actual base pose and
the planned pose of the frame just executed; palm targets (which live in the world) and the
walking goal are then expressed in the corrected frame, so the reference keeps aiming at the
real objects.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass

import numpy as np

from omega0.sim.motion.gait import DT, GaitConfig, GaitGenerator, min_jerk, wrap_angle
from omega0.sim.motion.ik import NOMINAL_POSTURE, IKTargets, WholeBodyIK
from omega0.sim.motion.robot_model import foot_site_height
from omega0.sim.types import WholeBodyTarget

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannerConfig:
    """Speed and acceleration limits of planned motion."""

    max_speed: float = 0.35  # m/s forward
    max_side_speed: float = 0.2  # m/s sideways
    max_yaw_rate: float = 0.8  # rad/s
    accel: float = 0.8  # m/s^2
    yaw_accel: float = 2.0  # rad/s^2
    gain: float = 1.5  # 1/s, base position P-gain
    yaw_gain: float = 2.0  # 1/s
    arrive_tolerance: float = 0.02  # m
    arrive_yaw_tolerance: float = 0.04  # rad
    stand_height: float = 0.75  # m, pelvis height while standing and walking
    palm_speed: float = 0.45  # m/s, average palm speed of a reach
    face_travel_distance: float = 1.0  # m: farther goals are walked to facing the way (else side-steps)

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_side_speed", "max_yaw_rate", "accel", "yaw_accel", "gain", "palm_speed"):
            if getattr(self, name) <= 0:
                raise ValueError(f"PlannerConfig.{name} must be > 0, got {getattr(self, name)}")


def se2_compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pose a ∘ b for (x, y, yaw) poses."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap_angle(a[2] + b[2])])


def se2_inverse(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def to_heading(pose: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """A world point (x, y, z) in the heading frame of a base pose (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = p_world[0] - pose[0], p_world[1] - pose[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, p_world[2]])


@dataclass
class Frame:
    target: WholeBodyTarget
    base_pose: np.ndarray  # planned (x, y, yaw) after this frame
    feet_z: tuple[float, float]  # swing heights (left, right), for tests/diagnostics


class MotionPlanner:
    """Planned robot state + the IK: one :meth:`emit` call makes one 30 Hz frame."""

    def __init__(self, base_pose, joints=None, height: float | None = None, config: PlannerConfig | None = None,
                 gait: GaitConfig | None = None, ik: WholeBodyIK | None = None):
        self.config = config or PlannerConfig()
        self.ik = ik or WholeBodyIK()
        self.pose = np.asarray(base_pose, dtype=np.float64)[:3].copy()
        self.height = float(self.config.stand_height if height is None else height)
        self.q = NOMINAL_POSTURE.copy() if joints is None else np.asarray(joints, dtype=np.float64).copy()
        self.gait = GaitGenerator(self.pose, gait)
        self.vel = np.zeros(2)  # commanded heading-frame velocity (without sway)
        self.yaw_rate = 0.0
        self.hand = np.zeros(2)
        self.palms: dict[str, np.ndarray | None] = {"left": None, "right": None}  # world targets
        self.normals: dict[str, np.ndarray | None] = {"left": None, "right": None}  # world palm normals
        # palm orientations (3, 3) in the frame palm_frame[side] names: when set, they replace the normal
        self.rots: dict[str, np.ndarray | None] = {"left": None, "right": None}
        self.palm_frame = {"left": "world", "right": "world"}  # "body": palms[side] and rots[side] in the heading frame
        self.torso_pitch = 0.0
        self.drift = np.zeros(3)  # actual ∘ planned^-1 correction (SE2)
        self.foot_z = foot_site_height()
        self.frames_emitted = 0
        self.last_ik = None

    # -- state --------------------------------------------------------------------------
    def corrected_pose(self, pose: np.ndarray | None = None) -> np.ndarray:
        return se2_compose(self.drift, self.pose if pose is None else pose)

    def set_drift(self, actual_pose: np.ndarray, planned_pose: np.ndarray) -> None:
        self.drift = se2_compose(np.asarray(actual_pose, dtype=np.float64)[:3], se2_inverse(planned_pose))

    def palm_rot_world(self, side: str) -> np.ndarray:
        """Current planned palm orientation (3, 3) in the (corrected) world frame."""
        _, rot = self.ik.site_pose(self.q, self.height, f"{side}_palm")
        return _yaw_matrix(self.corrected_pose()[2]) @ rot

    def palm_world(self, side: str) -> np.ndarray:
        """Current planned palm position in the (corrected) world frame."""
        p = self.ik.forward(self.q, self.height)[f"{side}_palm"]
        pose = self.corrected_pose()
        c, s = np.cos(pose[2]), np.sin(pose[2])
        return np.array([pose[0] + c * p[0] - s * p[1], pose[1] + s * p[0] + c * p[1], p[2]])

    # -- one frame ----------------------------------------------------------------------
    def emit(self, vel=None, yaw_rate: float | None = None, sway: bool = True) -> Frame:
        """Make the next frame from the current intents (palms, torso, height, hands)."""
        if vel is not None:
            self.vel = np.asarray(vel, dtype=np.float64)
        if yaw_rate is not None:
            self.yaw_rate = float(yaw_rate)
        vy_sway = self.gait.sway_velocity() if sway else 0.0
        v_cmd = self.vel + np.array([0.0, vy_sway])
        # Integrate like the World: the planar step in the mid-step heading, then the yaw.
        ym = self.pose[2] + 0.5 * self.yaw_rate * DT
        c, s = np.cos(ym), np.sin(ym)
        yaw = self.pose[2] + self.yaw_rate * DT
        self.pose = np.array([self.pose[0] + (c * v_cmd[0] - s * v_cmd[1]) * DT,
                              self.pose[1] + (s * v_cmd[0] + c * v_cmd[1]) * DT, wrap_angle(yaw)])
        c, s = np.cos(yaw), np.sin(yaw)
        vel_world = np.array([c * self.vel[0] - s * self.vel[1], s * self.vel[0] + c * self.vel[1]])
        feet = self.gait.tick(self.pose, vel_world, self.yaw_rate)
        targets = {}
        for side in ("left", "right"):
            f = feet[side]
            rel = to_heading(self.pose, np.array([f[0], f[1], 0.0]))
            targets[f"{side}_foot"] = np.array([rel[0], rel[1], self.foot_z + f[2], wrap_angle(f[3] - self.pose[2])])
        cpose = self.corrected_pose()
        palms = {side: None if p is None else (p.copy() if self.palm_frame[side] == "body" else to_heading(cpose, p))
                 for side, p in self.palms.items()}
        cz, sz = np.cos(cpose[2]), np.sin(cpose[2])
        normals = {side: None if n is None or palms[side] is None else
                   np.array([cz * n[0] + sz * n[1], -sz * n[0] + cz * n[1], n[2]]) for side, n in self.normals.items()}
        rz = np.array([[cz, sz, 0.0], [-sz, cz, 0.0], [0.0, 0.0, 1.0]])  # world -> heading
        rots = {side: None if r is None or palms[side] is None else (r if self.palm_frame[side] == "body" else rz @ r)
                for side, r in self.rots.items()}
        normals = {side: None if rots[side] is not None else n for side, n in normals.items()}
        res = self.ik.solve(IKTargets(self.height, targets["left_foot"], targets["right_foot"],
                                      left_palm=palms["left"], right_palm=palms["right"],
                                      left_palm_rot=rots["left"], right_palm_rot=rots["right"],
                                      left_palm_normal=normals["left"], right_palm_normal=normals["right"],
                                      torso_pitch=self.torso_pitch), self.q)
        self.q = res.joints
        self.last_ik = res
        if res.palm_error and max(res.palm_error.values()) > 0.03:
            log.debug("IK misses a palm target by %.3f m (frame %d)", max(res.palm_error.values()), self.frames_emitted)
        self.frames_emitted += 1
        target = WholeBodyTarget(joints=self.q.copy(), base_velocity=v_cmd, yaw_rate=self.yaw_rate,
                                 base_height=self.height, hand=self.hand.copy())
        return Frame(target, self.pose.copy(), (float(feet["left"][2]), float(feet["right"][2])))

    def set_hand(self, side: str, value: float, frames: int = 6):
        """Switch a hand command at once (a grasp closes in one step) and hold still ``frames``."""
        self.hand[0 if side == "left" else 1] = float(np.clip(value, 0.0, 1.0))
        yield from self.stand(frames)

    def carry(self, side: str) -> None:
        """Keep a palm where it is relative to the body (e.g. holding an object while walking), and its
        orientation, when one is set, too."""
        if self.rots[side] is not None and self.palm_frame[side] == "world":
            self.rots[side] = _yaw_matrix(-self.corrected_pose()[2]) @ self.rots[side]
        self.palms[side] = self.ik.forward(self.q, self.height)[f"{side}_palm"]
        self.palm_frame[side] = "body"

    def _world_frame(self, side: str) -> None:
        """A carried palm's orientation back in the world frame, before it gets a world target."""
        if self.rots[side] is not None and self.palm_frame[side] == "body":
            self.rots[side] = _yaw_matrix(self.corrected_pose()[2]) @ self.rots[side]
        self.palm_frame[side] = "world"

    def uncarry(self, side: str) -> None:
        """A carried palm's target and orientation back in the world frame, where they are now (after
        it, ``palms[side]`` is a world point that servo corrections can be added to)."""
        if self.palm_frame[side] == "body":
            self.palms[side] = self.palm_world(side)
            self._world_frame(side)

    # -- primitives (generators of frames) ------------------------------------------------
    def walk_to(self, goal, max_frames: int = 900):
        """Walk (omnidirectionally, with steps) until the corrected base pose reaches goal (x, y, yaw)."""
        cfg = self.config
        goal = np.asarray(goal, dtype=np.float64)
        for _ in range(max_frames):
            pose = self.corrected_pose()
            e = to_heading(pose, np.array([goal[0], goal[1], 0.0]))[:2]
            eyaw = wrap_angle(goal[2] - pose[2])
            dist = float(np.hypot(*e))
            if dist < cfg.arrive_tolerance and abs(eyaw) < cfg.arrive_yaw_tolerance and \
                    np.hypot(*self.vel) < 0.03 and not self.gait.walking:
                break
            # Far away: face the direction of travel while walking (humans walk forward).
            far = dist > cfg.face_travel_distance
            yaw_target = float(np.arctan2(e[1], e[0])) if far else eyaw
            v_des = cfg.gain * e
            v_des[0] = np.clip(v_des[0], -0.6 * cfg.max_speed, cfg.max_speed)
            v_des[1] = np.clip(v_des[1], -cfg.max_side_speed, cfg.max_side_speed)
            if far and abs(yaw_target) > 0.6:
                v_des *= 0.3  # turn mostly in place before a long walk
            # Decelerate to stop at the goal: v <= sqrt(2 a d).
            vmax = np.sqrt(2 * cfg.accel * max(dist - 0.5 * cfg.arrive_tolerance, 0.0))
            n = np.hypot(*v_des)
            if n > vmax and n > 0:
                v_des *= vmax / n
            w_des = float(np.clip(cfg.yaw_gain * yaw_target, -cfg.max_yaw_rate, cfg.max_yaw_rate))
            wmax = cfg.max_yaw_rate if far else np.sqrt(2 * cfg.yaw_accel * abs(eyaw))
            w_des = float(np.clip(w_des, -wmax, wmax))
            dv = np.clip(v_des - self.vel, -cfg.accel * DT, cfg.accel * DT)
            dw = float(np.clip(w_des - self.yaw_rate, -cfg.yaw_accel * DT, cfg.yaw_accel * DT))
            vel = self.vel + dv
            if dist < cfg.arrive_tolerance and np.hypot(*vel) < 0.03:
                vel = np.zeros(2)
            w = self.yaw_rate + dw
            if abs(eyaw) < cfg.arrive_yaw_tolerance and abs(w) < 0.05:
                w = 0.0
            yield self.emit(vel, w)
        # Stop cleanly (finish the swing, square the feet).
        yield from self.stand(0, settle=True)

    def stand(self, frames: int, settle: bool = False):
        """Hold still for ``frames`` frames (and, if settle, until the feet are home)."""
        self.vel = np.zeros(2)
        self.yaw_rate = 0.0
        i = 0
        while i < frames or (settle and self.gait.walking):
            yield self.emit()
            i += 1
            if i > frames + 200:
                break

    def move(self, frames: int | None = None, palms: dict | None = None, height: float | None = None,
             torso_pitch: float | None = None, hand: dict | None = None, via: dict | None = None,
             normals: dict | None = None, base_goal=None):
        """Move palms (world targets; None relaxes the arm) / height / torso / hands smoothly.

        ``palms`` maps side -> (3,) world point; ``via`` maps side -> an intermediate point the
        palm passes through (e.g. a raise before reaching under a shelf). ``hand`` maps
        side -> command in [0, 1]. ``normals`` maps side -> the world direction the palm faces
        (None frees it). ``base_goal`` (x, y, yaw) moves the base along a min-jerk path at the
        same time (stepping as it goes). Duration defaults to the path length / palm_speed.
        """
        cfg = self.config
        palms = palms or {}
        via = via or {}
        start = {side: self.palm_world(side) for side in ("left", "right")}
        paths = {}
        for side, n in (normals or {}).items():
            self.normals[side] = None if n is None else np.asarray(n, dtype=np.float64)
        for side, goal in palms.items():
            self._world_frame(side)
            if goal is None:
                self.palms[side] = None
                continue
            pts = [start[side]] + ([np.asarray(via[side], dtype=np.float64)] if side in via else []) + \
                [np.asarray(goal, dtype=np.float64)]
            paths[side] = pts
        length = max([sum(np.linalg.norm(b - a) for a, b in zip(p[:-1], p[1:], strict=True))
                      for p in paths.values()] + [0.0])
        h0, h1 = self.height, self.height if height is None else float(height)
        t0, t1 = self.torso_pitch, self.torso_pitch if torso_pitch is None else float(torso_pitch)
        hand0 = self.hand.copy()
        hand1 = hand0.copy()
        for side, v in (hand or {}).items():
            hand1[0 if side == "left" else 1] = float(v)
        b0 = self.pose.copy()  # the base path is planned in the planned frame (goal de-drifted)
        b1 = None if base_goal is None else se2_compose(se2_inverse(self.drift),
                                                        np.asarray(base_goal, dtype=np.float64))
        base_len = 0.0 if b1 is None else max(np.hypot(*(b1[:2] - b0[:2])) / (0.5 * cfg.max_speed),
                                                abs(wrap_angle(b1[2] - b0[2])) / (0.5 * cfg.max_yaw_rate))
        if frames is None:
            frames = int(np.ceil(max(length / cfg.palm_speed, abs(h1 - h0) / 0.25, abs(t1 - t0) / 0.8,
                                     float(np.max(np.abs(hand1 - hand0))) / 3.0, base_len) / DT)) + 6
        frames = max(int(frames), 1)
        for i in range(1, frames + 1):
            a = min_jerk(i / frames)
            vel, w = np.zeros(2), 0.0
            if b1 is not None:
                # Velocity that brings the planned pose to the min-jerk path point of this frame.
                goal = b0 + a * np.array([*(b1[:2] - b0[:2]), wrap_angle(b1[2] - b0[2])])
                pose = self.pose
                w = wrap_angle(goal[2] - pose[2]) / DT
                ym = pose[2] + 0.5 * w * DT
                dx, dy = goal[0] - pose[0], goal[1] - pose[1]
                vel = np.array([np.cos(ym) * dx + np.sin(ym) * dy, -np.sin(ym) * dx + np.cos(ym) * dy]) / DT
            for side, pts in paths.items():
                self.palms[side] = _along(pts, a)
            self.height = h0 + a * (h1 - h0)
            self.torso_pitch = t0 + a * (t1 - t0)
            self.hand = hand0 + a * (hand1 - hand0)
            yield self.emit(vel, w, sway=False)

    def frames_for_base_path(self, base_path, samples: int = 64) -> int:
        """Fewest frames for a min-jerk traversal of base_path(a) -> (x, y, yaw) within the
        walking limits (forward, backward, sideways, yaw); the min-jerk peak rate is 1.875x the mean."""
        cfg = self.config
        a = np.linspace(0.0, 1.0, samples + 1)
        pts = np.array([np.asarray(base_path(x), dtype=np.float64)[:3] for x in a])
        d = np.diff(pts, axis=0)
        yaw = pts[:-1, 2]
        fwd = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
        side = -np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1]
        dyaw = np.array([wrap_angle(v) for v in d[:, 2]])
        per_a = samples * np.stack([np.where(fwd >= 0, fwd / cfg.max_speed, -fwd / (0.6 * cfg.max_speed)),
                                    np.abs(side) / cfg.max_side_speed, np.abs(dyaw) / cfg.max_yaw_rate])
        return int(np.ceil(1.875 * float(per_a.max()) / DT))

    def move_along(self, frames: int, palm_paths: dict, base_path=None):
        """Follow parametric paths: palm_paths maps side -> f(a) world point, base_path f(a) -> (x, y, yaw),
        with a = min-jerk(i / frames). For motions that are not straight lines (a door's arc).
        With a base path, ``frames`` is raised to what the walking speed limits need."""
        b_plan = None
        if base_path is not None:
            frames = max(int(frames), self.frames_for_base_path(base_path))
            inv = se2_inverse(self.drift)
            b_plan = lambda a: se2_compose(inv, np.asarray(base_path(a), dtype=np.float64))  # noqa: E731
        for side in palm_paths:
            self._world_frame(side)
        for i in range(1, int(frames) + 1):
            a = min_jerk(i / frames)
            for side, fn in palm_paths.items():
                self.palms[side] = np.asarray(fn(a), dtype=np.float64)
            vel, w = np.zeros(2), 0.0
            if b_plan is not None:
                goal, pose = b_plan(a), self.pose
                w = wrap_angle(goal[2] - pose[2]) / DT
                ym = pose[2] + 0.5 * w * DT
                dx, dy = goal[0] - pose[0], goal[1] - pose[1]
                vel = np.array([np.cos(ym) * dx + np.sin(ym) * dy, -np.sin(ym) * dx + np.cos(ym) * dy]) / DT
            yield self.emit(vel, w, sway=False)


def _yaw_matrix(yaw: float) -> np.ndarray:
    """The (3, 3) rotation by yaw about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _along(points: list[np.ndarray], a: float) -> np.ndarray:
    """Point at arc-length fraction a along a polyline."""
    seg = [np.linalg.norm(b - p) for p, b in zip(points[:-1], points[1:], strict=True)]
    total = sum(seg)
    if total < 1e-9:
        return points[-1].copy()
    d = a * total
    for p, b, ln in zip(points[:-1], points[1:], seg, strict=True):
        if d <= ln:
            return p + (b - p) * (d / ln if ln > 0 else 1.0)
        d -= ln
    return points[-1].copy()  # a == 1 (up to rounding)


class ReferenceStream:
    """Buffers frames from a generator so W future frames are always available.

    ``window(W)`` returns the next W targets (padding with holds when the script has ended)
    and consumes the first one; ``done`` turns true once the script is exhausted and its
    last frame has been handed out.
    """

    def __init__(self, planner: MotionPlanner, script):
        self.planner = planner
        self.script = script
        self.buffer: deque[Frame] = deque()
        self.exhausted = False
        self.last_popped: Frame | None = None
        self.pending = 0  # script frames still in the buffer

    def _fill(self, n: int) -> None:
        while len(self.buffer) < n:
            if not self.exhausted:
                try:
                    self.buffer.append(next(self.script))
                    self.pending += 1
                    continue
                except StopIteration:
                    self.exhausted = True
            self.buffer.append(self.planner.emit(np.zeros(2), 0.0))

    @property
    def done(self) -> bool:
        """The script has ended and every frame it made has been handed out."""
        return self.exhausted and self.pending == 0

    def window(self, w: int, actual_pose=None) -> list[WholeBodyTarget]:
        if actual_pose is not None and self.last_popped is not None:
            self.planner.set_drift(actual_pose, self.last_popped.base_pose)
        self._fill(w)
        frames = [f.target for f in list(self.buffer)[:w]]
        self.last_popped = self.buffer.popleft()
        self.pending = max(self.pending - 1, 0)
        return frames
