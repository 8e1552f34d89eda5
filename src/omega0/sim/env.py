"""``HouseholdEnv``: the gymnasium-style closed-loop environment of the household benchmark.

```
 reset(seed) ─► rng ─► task.build(new_scene(), rng) ─► World ─► obs
 step(action66 = [latent 64, hand 2], unnormalized)
      └─► controller.step(latent, hand)   (the latent decoder: latent + proprio -> WholeBodyTarget)
             └─► World.apply_target       (kinematic whole-body execution + object physics)
      ─► obs, reward, terminated, truncated, info
```

Observations are keyed like the dataset: IMAGE_EGO, IMAGE_EXO (uint8 (H,W,3)), DEPTH_EXO
(uint16 (H,W) mm), STATE (float32 (49,)) and "task" (the instruction). ``info["stages"]`` holds the
latched 0/1 stage marks. Each stage latches on its own, the first step its condition becomes true,
and stays latched, so that a later stage earns its mark even after an earlier one failed (the
paper's score is not a prefix measure; its progress is, and is computed from these marks). A
condition already true at reset (a fridge door that starts closed, for "close the door") counts
only once it has been false and becomes true again: a mark means the policy achieved it.
``reward`` is the number of stages newly latched this step; ``terminated`` when all are latched;
``truncated`` at the time limit.
The same seed gives the same layout, whatever the policy.

With ``lazy_images=True`` an observation renders each image when it is first read (a
:class:`LazyObservation`): a policy that looks every K steps, and only at its own view, pays for
one render pass in K instead of two every step. Its images must be read before the env steps
again (reading one later raises: it would show another moment); the images are the same as
eagerly rendered ones.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from omega0.data.keys import DEPTH_EXO, IMAGE_EXO, STATE, TASK, VIEW_KEYS
from omega0.embodiment import ACTION_DIM, HAND_COMMAND_DIM, LATENT_DIM
from omega0.fileio import atomic_write
from omega0.registry import lookup
from omega0.sim.object_poses import heading_frame_positions, object_bodies
from omega0.sim.render import contact_sheet
from omega0.sim.scene import SceneConfig, new_scene
from omega0.sim.tasks import make_task
from omega0.sim.types import WholeBodyTarget
from omega0.sim.world import World, WorldConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EnvConfig:
    """Scene, world and observation settings of the env."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    fps: int = 30

    def __post_init__(self) -> None:
        if abs(self.world.control_hz - self.fps) > 1e-9:
            raise ValueError(f"EnvConfig: fps {self.fps} must equal world.control_hz {self.world.control_hz}")


ENV_PRESETS: dict[str, EnvConfig] = {
    "sim": EnvConfig(),  # the benchmark: 96 x 96 views, as the dataset
    "tiny": EnvConfig(world=WorldConfig(render_size=(32, 32), settle_s=0.1)),  # fast tests
}


def get_env_config(name: str) -> EnvConfig:
    """An env preset by name ("sim", "tiny"); an unknown name suggests the closest one."""
    return lookup(ENV_PRESETS, name, "env preset")


class HouseholdEnv:
    """One household task as a gymnasium-style env (see the module docstring).

    task_name: a registered task (``omega0.sim.tasks.make_task``) — or pass ``task=`` an object with
    the Task interface (``build``, ``instruction``, ``check``, ``stages``, ``time_limit_s``, ``name``).
    controller: anything with ``step(latent (64,), hand (2,))`` that drives ``env.world`` (e.g.
    ``omega0.sim.controller.SimLatentController``); or give ``codec=`` (a MotionCodec) and the env
    wraps it. Without either, the shipped default codec is loaded on the first ``step``.
    views: which images observations carry; ``render=False`` gives state-only observations;
    ``lazy_images=True`` renders each image only when it is read (see the module docstring).
    config: an :class:`EnvConfig` or a preset name ("sim", "tiny").
    """

    metadata = {"render_fps": 30}

    def __init__(self, task_name: str | None = None, seed: int | None = None, controller=None, views=VIEW_KEYS,
                 config: EnvConfig | None = None, task=None, codec=None, max_steps: int | None = None,
                 render: bool = True, lazy_images: bool = False, privileged_objects: int = 0):
        if task is None:
            if task_name is None:
                raise ValueError("HouseholdEnv needs a task_name or a task object")
            task = make_task(task_name)
        self.task = task
        if isinstance(config, str):
            config = get_env_config(config)
        self.config = config or EnvConfig()
        self.fps = self.config.fps
        unknown = [v for v in views if v not in VIEW_KEYS]
        if unknown:
            raise KeyError(f"HouseholdEnv: unknown view(s) {unknown}; known: {list(VIEW_KEYS)}")
        self.views = tuple(views) if render else ()
        self.lazy_images = bool(lazy_images)
        if privileged_objects < 0:
            raise ValueError(f"HouseholdEnv: privileged_objects must be >= 0, got {privileged_objects}")
        self.privileged_objects = int(privileged_objects)  # > 0: the perception oracle's state (see _state)
        self._moment = 0  # counts resets and steps: which moment a LazyObservation shows
        self._controller = controller
        self._codec = codec
        self._max_steps_override = max_steps
        self._default_seed = seed
        self.world: World | None = None
        self.layout = None
        self.instruction = ""
        self.seed: int | None = None
        self.stages: list[int] = []
        self.steps = 0
        self.last_target: WholeBodyTarget | None = None

    # ------------------------------------------------------------------ properties
    @property
    def stage_names(self) -> list[str]:
        return list(self.task.stages)

    @property
    def max_steps(self) -> int:
        if self._max_steps_override is not None:
            return int(self._max_steps_override)
        return int(round(self.task.time_limit_s * self.fps))

    @property
    def controller(self):
        if self._controller is None:
            try:
                # lazy: the controller needs torch; step_target() works without it
                from omega0.sim.controller import MotionCodec, SimLatentController
            except ImportError as err:
                raise RuntimeError("HouseholdEnv.step(action66) needs the latent controller "
                                   "(omega0.sim.controller); pass controller= or use step_target()") from err
            codec = self._codec if self._codec is not None else MotionCodec.load_default()
            self._controller = SimLatentController(self, codec)
        return self._controller

    # ------------------------------------------------------------------ gym API
    def reset(self, seed: int | None = None) -> dict:
        """Build the task's layout for ``seed`` (None: the constructor's seed, else a fresh one) -> obs."""
        if seed is None:
            seed = self._default_seed
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**31))
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        if self.world is not None:
            self.world.close()
        spec = new_scene(self.config.scene)
        self.layout = self.task.build(spec, rng)
        self.world = World(spec, self.config.world)
        start = getattr(self.layout, "robot_start", (0.0, 0.0, 0.0))
        joints = getattr(self.layout, "robot_joints", None)
        self.world.reset(base=tuple(start), joints=joints)
        on_reset = getattr(self.task, "on_reset", None)
        if on_reset is not None:  # tasks may set joint states (an open drawer) after compile
            on_reset(self.world, self.layout)
        self.instruction = str(self.task.instruction(self.layout))
        self.stages = [0] * len(self.task.stages)
        self._armed = [True] * len(self.task.stages)  # False while a condition true at reset still holds
        self.steps = 0
        self.last_target = None
        if self._controller is not None and hasattr(self._controller, "reset"):
            if getattr(self._controller, "world", self.world) is not self.world and hasattr(self._controller, "world"):
                self._controller.world = self.world  # the controller follows the env's rebuilt world
            self._controller.reset()
        self._armed = [not ok for ok in self._conditions()]
        self._moment += 1
        return self._observation()

    def step(self, action: np.ndarray):
        """One 30 Hz step with an UNNORMALIZED action [latent 64, hand 2]."""
        self._check_ready()
        a = np.asarray(action, dtype=np.float32).reshape(-1)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"HouseholdEnv.step: action must have shape ({ACTION_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("HouseholdEnv.step: action is not finite at indices "
                             f"{np.flatnonzero(~np.isfinite(a)).tolist()}")
        ctrl = self.controller
        if getattr(ctrl, "world", self.world) is not self.world:
            ctrl.world = self.world
        ctrl.step(a[:LATENT_DIM], a[LATENT_DIM : LATENT_DIM + HAND_COMMAND_DIM])
        self.last_target = getattr(ctrl, "last_target", None)
        return self._after_step()

    def step_target(self, target: WholeBodyTarget):
        """One step that bypasses the codec: the world tracks ``target`` directly."""
        self._check_ready()
        self.world.apply_target(target)
        self.last_target = target
        return self._after_step()

    @staticmethod
    def render_video(path: str | Path, frames, fps: int = 30, scale: int = 2) -> Path:
        """MP4 of a trial from its observations (see :func:`render_video`)."""
        return render_video(path, frames, fps=fps, scale=scale)

    def close(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None

    def __enter__(self) -> HouseholdEnv:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _check_ready(self) -> None:
        if self.world is None:
            raise RuntimeError("HouseholdEnv: call reset() before step()")

    def _after_step(self):
        self._moment += 1
        self.steps += 1
        newly = self._update_stages()
        terminated = bool(self.stages) and all(self.stages)
        truncated = (not terminated) and self.steps >= self.max_steps
        return self._observation(), float(newly), terminated, truncated, self.info()

    def _conditions(self) -> list[bool]:
        cond = [bool(c) for c in self.task.check(self.world, self.layout)]
        if len(cond) != len(self.stages):
            raise ValueError(f"task {self.task.name!r}: check() returned {len(cond)} conditions for {len(self.stages)} "
                             "stages")
        return cond

    def _update_stages(self) -> int:
        newly = 0
        for i, ok in enumerate(self._conditions()):
            if self.stages[i]:
                continue
            if ok and self._armed[i]:
                self.stages[i] = 1
                newly += 1
            elif not ok:
                self._armed[i] = True
        return newly

    def info(self) -> dict:
        return {
            "stages": list(self.stages),
            "stage_names": self.stage_names,
            "success": bool(self.stages) and all(self.stages),
            "steps": self.steps,
            "seed": self.seed,
            "time_s": self.steps / self.fps,
        }

    def _state(self) -> np.ndarray:
        """The robot's state; with `privileged_objects` > 0 (the `g1_dex3_oracle` embodiment, a diagnostic)
        followed by that many task objects' positions in the heading frame, zero-padded."""
        state = self.world.robot_state()
        if not self.privileged_objects:
            return state

        bodies = object_bodies(self.layout)[: self.privileged_objects]
        extra = np.zeros((self.privileged_objects, 3), np.float32)
        extra[: len(bodies)] = heading_frame_positions(self.world, bodies)
        return np.concatenate([state, extra.ravel()]).astype(np.float32)

    def _observation(self) -> dict | LazyObservation:
        if self.lazy_images and self.views:
            return LazyObservation(self, {STATE: self._state(), TASK: self.instruction})
        obs = self.world.render(self.views) if self.views else {}
        obs[STATE] = self._state()
        obs[TASK] = self.instruction
        return obs


class LazyObservation(Mapping):
    """An observation of a ``HouseholdEnv(lazy_images=True)``: state and task at once, each image
    rendered when first read (exo RGB and exo depth together: they are one render pass). Its keys
    are those of the eager observation; reading an unrendered image after the env has stepped or
    been reset raises a RuntimeError."""

    def __init__(self, env: HouseholdEnv, values: dict) -> None:
        self._env, self._moment = env, env._moment
        self._views = env.views
        self._values = values

    def __getitem__(self, key):
        if key in self._values:
            return self._values[key]
        if key not in self._views:
            raise KeyError(key)
        env = self._env
        if env._moment != self._moment or env.world is None:
            raise RuntimeError(f"observation image {key!r} read after the env stepped on: read the images of an "
                               "observation before the next step (or use HouseholdEnv(lazy_images=False))")
        group = (key,) if key not in (IMAGE_EXO, DEPTH_EXO) else tuple(
            v for v in self._views if v in (IMAGE_EXO, DEPTH_EXO) and v not in self._values)
        self._values.update(env.world.render(group))
        return self._values[key]

    def __contains__(self, key) -> bool:
        return key in self._views or key in self._values

    def __iter__(self) -> Iterator[str]:
        yield from self._views
        yield from (k for k in self._values if k not in self._views)

    def __len__(self) -> int:
        return len(self._views) + sum(k not in self._views for k in self._values)


def video_frame(obs: dict, views=VIEW_KEYS) -> np.ndarray:
    """One video frame from an observation: its views side by side (depth as grey)."""
    present = [obs[k] for k in views if k in obs]
    if not present:
        raise KeyError(f"video_frame: the observation has none of the views {list(views)}")
    return contact_sheet(present, pad=0)


def render_video(path: str | Path, frames, fps: int = 30, scale: int = 2) -> Path:
    """Write an MP4 (H.264 via PyAV, atomically) of ``frames``: (H,W,3) uint8 arrays or observations."""
    import av  # lazy: PyAV only where video is read or written

    imgs = [video_frame(f) if isinstance(f, dict) else np.asarray(f, dtype=np.uint8) for f in frames]
    if not imgs:
        raise ValueError(f"render_video {path}: no frames")
    if scale > 1:
        imgs = [np.repeat(np.repeat(im, scale, axis=0), scale, axis=1) for im in imgs]
    h, w = imgs[0].shape[:2]
    h2, w2 = h - h % 2, w - w % 2  # yuv420p needs even sizes
    path = Path(path)

    def write(tmp: Path) -> None:
        with av.open(str(tmp), "w", format="mp4") as container:
            stream = container.add_stream("libx264" if "libx264" in av.codecs_available else "mpeg4", rate=fps)
            stream.width, stream.height, stream.pix_fmt = w2, h2, "yuv420p"
            for im in imgs:
                if im.shape[:2] != (h, w):
                    raise ValueError(f"render_video {path}: frame size {im.shape[:2]} differs from {(h, w)}")
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(im[:h2, :w2, :3]), format="rgb24")
                for packet in stream.encode(frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)

    return atomic_write(path, write, suffix=".mp4")


__all__ = ["ENV_PRESETS", "EnvConfig", "HouseholdEnv", "get_env_config", "render_video", "video_frame"]
