"""The household benchmark as registered Gymnasium environments: ``omega0/<Task>-v0``.

    import gymnasium
    import omega0.sim.gym  # noqa: F401  (registers every task; gymnasium 1.x loads no plugins itself)

    env = gymnasium.make("omega0/PickAndPlace-v0", render_mode="rgb_array")
    obs, info = env.reset(seed=0)          # seed s: the layout of trial s of `omega0 eval rollout --seed 0`
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Without the import, ``gymnasium.make("omega0.sim.gym:omega0/PickAndPlace-v0")`` imports it
itself. One id per task of ``omega0.sim.tasks.TASKS`` (the task class's name, ``pick_and_place`` ->
``omega0/PickAndPlace-v0``); `ENV_IDS` maps task names to ids.

Spaces (images at the env preset's render size, 96 x 96 for "sim"):

- observation: ``Dict`` of ``observation.images.ego`` and ``observation.images.exo`` (uint8
  (H, W, 3) RGB), ``observation.depth.exo`` (uint16 (H, W), millimetres), ``observation.state``
  (float32 (49,), the robot's raw proprioceptive state) and ``task`` (``Text``: the instruction) —
  the keys and units of the datasets and of the policy protocol;
- action: ``Box(66,)`` float32 in the controller's units, UNNORMALIZED: the 64-D motion latent in
  [-1, 1] (the FSQ codec's range) then the two hand commands in [0, 1] (0 open, 1 closed). Values
  outside are clipped by the controller, as in ``HouseholdEnv``.

``reward`` is the number of stages newly latched this step; ``terminated`` when every stage is
latched, ``truncated`` at the task's time limit (or ``max_steps``), exactly as ``HouseholdEnv``;
``info`` carries the latched stage marks (``stages``, ``stage_names``, ``success``, ``steps``,
``seed``, ``time_s``). ``reset(seed=s)`` builds the layout of seed ``s`` (the same seed, the same
layout, whatever the policy); ``reset()`` without a seed draws the layout seed from the env's
``np_random``, so a seeded sequence of resets is reproducible. ``render_mode="rgb_array"``
renders the last observation as the rollout videos do (ego | exo | exo depth, side by side).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence as SequenceABC
from typing import Any

import numpy as np

from omega0.sim.collect import load_codec
from omega0.sim.env import HouseholdEnv, get_env_config, video_frame
from omega0.sim.tasks import TASKS

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering unless the user chose a backend

import gymnasium  # noqa: E402
from gymnasium import spaces  # noqa: E402
from gymnasium.vector.utils import read_from_shared_memory  # noqa: E402

from omega0.data.keys import DEPTH_EXO, IMAGE_EGO, IMAGE_EXO, STATE, TASK, VIEW_KEYS  # noqa: E402
from omega0.embodiment import ACTION_DIM, HAND_COMMAND_DIM, LATENT_DIM  # noqa: E402
from omega0.registry import lookup

NAMESPACE = "omega0"
VERSION = 0
MAX_INSTRUCTION_CHARS = 4096  # the policy server's limit on a task instruction
# The instruction's characters: printable ASCII (every task's instructions are ASCII).
# A str, not a set: its order is the character index shared memory uses, the same in every process.
INSTRUCTION_CHARSET = "".join(chr(c) for c in range(32, 127))
STATE_DIM = 49


class InstructionText(spaces.Text):
    """The instruction's ``Text`` space. Gymnasium 1.4's ``AsyncVectorEnv`` (shared memory, the
    default) reads a ``Text`` from shared memory once, when the vector env is built, so every
    later observation would show that first (blank) text; for this space the read is live (see
    `_LiveText`), so vectorized observations carry each episode's instruction."""


class _LiveText(SequenceABC):
    """The strings in a vector env's shared memory as they are now; a deep copy (what the vector
    env returns with copy=True, its default) is a plain tuple of str."""

    def __init__(self, space: spaces.Text, memory, n: int) -> None:
        self._space, self._memory, self._n = space, memory, n

    def _values(self) -> tuple[str, ...]:
        data = np.frombuffer(self._memory.get_obj(), dtype=np.int32).reshape(self._n, self._space.max_length)
        chars, size = self._space.character_list, len(self._space.character_set)
        return tuple("".join(chars[v] for v in row if v < size) for row in data)

    def __getitem__(self, i):
        return self._values()[i]

    def __len__(self) -> int:
        return self._n

    def __deepcopy__(self, memo) -> tuple[str, ...]:
        return self._values()

    def __eq__(self, other) -> bool:
        return tuple(self._values()) == tuple(other)

    def __repr__(self) -> str:
        return repr(self._values())


@read_from_shared_memory.register(InstructionText)
def _read_instruction(space: InstructionText, shared_memory, n: int = 1) -> _LiveText:
    return _LiveText(space, shared_memory, n)


def env_id(task: str) -> str:
    """The Gymnasium id of a task name (``pick_and_place`` -> ``omega0/PickAndPlace-v0``)."""
    if task not in TASKS:
        lookup(TASKS, task, "task")  # raises, naming the closest task
    return f"{NAMESPACE}/{TASKS[task].__name__}-v{VERSION}"


def action_bounds() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the action: latent in [-1, 1], hand commands in [0, 1]."""
    low = np.concatenate([-np.ones(LATENT_DIM), np.zeros(HAND_COMMAND_DIM)]).astype(np.float32)
    high = np.ones(ACTION_DIM, dtype=np.float32)
    return low, high


class Omega0Env(gymnasium.Env):
    """One household task as a Gymnasium env over ``HouseholdEnv`` (see the module docstring).

    task: a task name (``omega0.sim.tasks.TASKS``); config: an env preset name ("sim", "tiny") or an
    ``EnvConfig``; max_steps: cap on steps per episode (default the task's time limit);
    controller_dir: a motion codec checkpoint (default the shipped one).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, task: str = "pick_and_place", render_mode: str | None = None, config: Any = "sim",
                 max_steps: int | None = None, controller_dir: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Omega0Env: render_mode must be None or one of {self.metadata['render_modes']}, "
                             f"got {render_mode!r}")
        if max_steps is not None and (isinstance(max_steps, bool) or int(max_steps) != max_steps or max_steps < 1):
            raise ValueError(f"Omega0Env: max_steps must be a positive integer or None, got {max_steps!r}")
        self.render_mode = render_mode
        self.task_name = task
        env_config = get_env_config(config) if isinstance(config, str) else config
        self._env = HouseholdEnv(task, codec=load_codec(controller_dir), views=VIEW_KEYS, config=env_config,
                                 max_steps=max_steps)
        self.metadata = {**self.metadata, "render_fps": self._env.fps}
        h, w = self._env.config.world.render_size
        self.observation_space = spaces.Dict({
            IMAGE_EGO: spaces.Box(0, 255, (h, w, 3), np.uint8),
            IMAGE_EXO: spaces.Box(0, 255, (h, w, 3), np.uint8),
            DEPTH_EXO: spaces.Box(0, np.iinfo(np.uint16).max, (h, w), np.uint16),
            STATE: spaces.Box(-np.inf, np.inf, (STATE_DIM,), np.float32),
            TASK: InstructionText(MAX_INSTRUCTION_CHARS, min_length=1, charset=INSTRUCTION_CHARSET),
        })
        low, high = action_bounds()
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._last_obs: dict | None = None

    @property
    def household(self):
        """The wrapped ``HouseholdEnv`` (its world, layout and task)."""
        return self._env

    @property
    def max_steps(self) -> int:
        return self._env.max_steps

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:  # from the env's generator: a seeded sequence of resets is reproducible
            seed = int(self.np_random.integers(0, 2**31 - 1))
        obs = self._observation(self._env.reset(seed=int(seed)))
        return obs, self._env.info()

    def step(self, action):
        obs, reward, terminated, truncated, info = self._env.step(np.asarray(action, dtype=np.float32))
        return self._observation(obs), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array" or self._last_obs is None:
            return None

        return video_frame(self._last_obs)

    def close(self) -> None:
        self._env.close()
        super().close()

    def _observation(self, obs) -> dict[str, Any]:
        out = {k: np.asarray(obs[k]) for k in VIEW_KEYS}
        out[STATE] = np.asarray(obs[STATE], dtype=np.float32)
        out[TASK] = str(obs[TASK])
        self._last_obs = out
        return out


def register_envs() -> list[str]:
    """Register ``omega0/<Task>-v0`` for every task (idempotent); returns the ids."""
    ids = []
    for name in TASKS:
        eid = env_id(name)
        if eid not in gymnasium.registry:
            gymnasium.register(id=eid, entry_point="omega0.sim.gym:Omega0Env", kwargs={"task": name})
        ids.append(eid)
    return ids


def make_env_fn(task_or_id: str, **kwargs: Any):
    """A picklable env constructor for ``gymnasium.vector.AsyncVectorEnv`` (any start method):
    ``AsyncVectorEnv([make_env_fn("pick_and_place")] * 2)``."""
    return functools.partial(_make, task_or_id, kwargs)


def _make(task_or_id: str, kwargs: dict[str, Any]):
    register_envs()
    eid = task_or_id if "/" in task_or_id else env_id(task_or_id)
    return gymnasium.make(eid, **kwargs)


def _register_all() -> dict[str, str]:
    return dict(zip(TASKS, register_envs(), strict=True))


ENV_IDS: dict[str, str] = _register_all()  # task name -> id; registered on import

__all__ = ["ENV_IDS", "InstructionText", "Omega0Env", "action_bounds", "env_id", "make_env_fn", "register_envs"]
