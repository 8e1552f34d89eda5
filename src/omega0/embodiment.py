"""Named embodiment specs: joint names in order and the state/action layout.

Dimensions everywhere in omega0 come from these specs, never from literals.
The action is the same for every embodiment: a 64-D whole-body controller latent
(2 tokens x 32, as SONIC's) followed by the left and right hand commands in
[0, 1] (1 = fully closed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from omega0.registry import lookup

LATENT_TOKENS = 2
LATENT_TOKEN_DIM = 32
LATENT_DIM = LATENT_TOKENS * LATENT_TOKEN_DIM  # 64
HAND_COMMAND_DIM = 2  # left, right
ACTION_DIM = LATENT_DIM + HAND_COMMAND_DIM  # 66
TORSO_ROT_DIM = 6  # continuous 6-D rotation (first two columns of R)

# The 29 Unitree G1 body joints in MuJoCo (menagerie) order.
G1_BODY_JOINTS: tuple[str, ...] = tuple(
    [
        f"{side}_{j}_joint"
        for side in ("left", "right")
        for j in ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
    ]
    + ["waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint"]
    + [
        f"{side}_{j}_joint"
        for side in ("left", "right")
        for j in (
            "shoulder_pitch",
            "shoulder_roll",
            "shoulder_yaw",
            "elbow",
            "wrist_roll",
            "wrist_pitch",
            "wrist_yaw",
        )
    ]
)

# Inspire DexHand: 6 actuated DoF per hand (the paper's hands).
INSPIRE_HAND_JOINTS: tuple[str, ...] = tuple(
    f"{side}_{j}_joint"
    for side in ("left", "right")
    for j in ("pinky", "ring", "middle", "index", "thumb_bend", "thumb_rotation")
)

# Unitree Dex3: 7 DoF per hand, named as in mujoco_menagerie's g1_with_hands.xml.
DEX3_HAND_JOINTS: tuple[str, ...] = tuple(
    f"{side}_hand_{j}_joint"
    for side in ("left", "right")
    for j in ("thumb_0", "thumb_1", "thumb_2", "middle_0", "middle_1", "index_0", "index_1")
)


@dataclass(frozen=True)
class Embodiment:
    """State layout: [body joints, hand joints, 6-D torso rotation]."""

    name: str
    body_joints: tuple[str, ...]
    hand_joints: tuple[str, ...]
    description: str = ""
    # Privileged simulator state appended to the state (a diagnostic oracle, never a deployable policy):
    # this many task objects' (x, y, z) in the robot's heading frame, zero-padded.
    privileged_objects: int = 0

    def __post_init__(self) -> None:
        if len(set(self.body_joints + self.hand_joints)) != len(self.body_joints) + len(self.hand_joints):
            raise ValueError(f"embodiment {self.name!r}: joint names must be unique")

    @property
    def num_body_joints(self) -> int:
        return len(self.body_joints)

    @property
    def num_hand_joints(self) -> int:
        return len(self.hand_joints)

    @property
    def privileged_dim(self) -> int:
        return 3 * self.privileged_objects

    @property
    def state_dim(self) -> int:
        return self.num_body_joints + self.num_hand_joints + TORSO_ROT_DIM + self.privileged_dim

    @property
    def action_dim(self) -> int:
        return ACTION_DIM

    @property
    def latent_dim(self) -> int:
        return LATENT_DIM

    def state_slices(self) -> dict[str, slice]:
        b, h = self.num_body_joints, self.num_hand_joints
        out = {"body": slice(0, b), "hand": slice(b, b + h), "torso_rot6d": slice(b + h, b + h + TORSO_ROT_DIM)}
        if self.privileged_dim:
            out["privileged_objects"] = slice(b + h + TORSO_ROT_DIM, self.state_dim)
        return out

    def state_names(self) -> list[str]:
        return (list(self.body_joints) + list(self.hand_joints) + [f"torso_rot6d_{i}" for i in range(TORSO_ROT_DIM)]
                + [f"object{k}_{a}" for k in range(self.privileged_objects) for a in "xyz"])

    def action_names(self) -> list[str]:
        return [f"latent_{i}" for i in range(LATENT_DIM)] + ["hand_left", "hand_right"]


EMBODIMENTS: dict[str, Embodiment] = {
    "g1_inspire": Embodiment(
        "g1_inspire", G1_BODY_JOINTS, INSPIRE_HAND_JOINTS, "Unitree G1 (29 DoF) with Inspire hands: the paper's robot"
    ),
    "g1_dex3": Embodiment(
        "g1_dex3", G1_BODY_JOINTS, DEX3_HAND_JOINTS,
        "Unitree G1 (29 DoF) with Dex3 hands: the embedded simulator's robot"
    ),
    # The perception oracle (diagnostic only): the simulator's robot whose state also carries where the
    # task objects are (`omega0 sim collect --oracle`); a policy trained on it says how much of the gap
    # to the expert is perception. It cannot be deployed: no real robot reports these numbers.
    "g1_dex3_oracle": Embodiment(
        "g1_dex3_oracle", G1_BODY_JOINTS, DEX3_HAND_JOINTS,
        "g1_dex3 + 6 task objects' positions in the heading frame (privileged; a diagnostic oracle)",
        privileged_objects=6,
    ),
}


def get_embodiment(name: str) -> Embodiment:
    """Look an embodiment up by name; an unknown name suggests the closest one."""
    return lookup(EMBODIMENTS, name, "embodiment")


def check_norm_stats(ns, embodiment, who: str) -> None:
    """Refuse missing norm stats, or stats of another embodiment or size (``who``: the model, for the
    message). Any object with ``embodiment``, ``normalize_state`` and ``normalize_action`` is checked."""
    if ns is None:
        raise ValueError(f"{who} needs norm_stats (never run a policy un-normalized)")
    name = getattr(ns, "embodiment", None)
    name = getattr(name, "name", name)
    if name != embodiment.name:
        raise ValueError(f"norm stats are for embodiment {name!r}, the policy for {embodiment.name!r}")
    S, A = embodiment.state_dim, embodiment.action_dim
    try:
        s = ns.normalize_state(np.zeros((1, S), np.float32))
        a = ns.normalize_action(np.zeros((1, A), np.float32))
    except Exception as exc:  # noqa: BLE001 - report which part does not fit
        raise ValueError(f"norm stats do not fit state dim {S} / action dim {A}: {exc}") from exc
    if np.shape(s)[-1] != S or np.shape(a)[-1] != A:
        raise ValueError(f"norm stats give state dim {np.shape(s)[-1]} / action dim {np.shape(a)[-1]}; "
                         f"expected {S} / {A}")
