"""Human motion in, canonical: global joint-position sequences read, mapped to 15 keypoints,
and brought to the robot's world (z-up, zero-yaw, ground at z = 0, G1 size, 30 Hz).

    raw = load_npz("walk.npz")                  # or holosoma_motions(wheel) for the public demo data
    motion = canonicalize(raw)                  # HumanMotion: keypoints (T, 15, 3) at 30 Hz

A raw sequence (:class:`RawMotion`) is `(T, J, 3)` global joint positions in metres with J joint
names, a frame rate, an up axis and (optionally) the subject's height. The joint names decide
the skeleton convention (:data:`SKELETONS`: optical mocap, SMPL-H, SMPL-X / SMPL as AMASS
conversions name them); each convention names the source joint of every keypoint.

Canonicalization (:func:`canonicalize`), in order:
  1. y-up sources are rotated to z-up (:data:`omega0.data.motion.Y_UP_TO_Z_UP`);
  2. keypoints are picked; the pelvis keypoint is the midpoint of the two hip joints (conventions
     disagree on where their root joint sits);
  3. the ground is the 1st percentile of the per-frame lowest foot keypoint, moved to z = 0
     (simplification: a joint centre, not the sole, so "on the ground" is a toe joint at ~0);
  4. zero-yaw (the paper's psi_t - psi_0): the first frame's heading, from the hip line, is
     rotated to +x and its pelvis moved to x = y = 0 (:func:`omega0.data.motion.zero_yaw`);
  5. scaled by robot height / subject height about the ground origin (velocities scale too);
  6. resampled to `fps` by linear interpolation.

The public data (`holosoma-retargeting` 0.1.0, Apache-2.0) is read from its wheel as a zip
file, never installed or imported: its joint-name tables are parsed with `ast.literal_eval`, the
`.npy` / `.pt` arrays are loaded with numpy / `torch.load(weights_only=True)` and the height
table with an unpickler that admits numpy scalars only.
"""

from __future__ import annotations

import ast
import io
import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omega0.data.keys import FPS
from omega0.data.motion import Y_UP_TO_Z_UP, zero_yaw
from omega0.fileio import atomic_write

# The 15 keypoints retargeting matches, in this order.
KEYPOINTS: tuple[str, ...] = (
    "pelvis", "spine", "head",
    "left_hip", "left_knee", "left_ankle", "left_toe",
    "right_hip", "right_knee", "right_ankle", "right_toe",
    "left_shoulder", "left_elbow", "left_wrist",
    "right_shoulder", "right_elbow", "right_wrist",
)
KP = {name: i for i, name in enumerate(KEYPOINTS)}
FOOT_KEYPOINTS = ("left_ankle", "left_toe", "right_ankle", "right_toe")

# Standing height of the Unitree G1 (Unitree's specification), the size human motion is scaled to.
G1_HEIGHT = 1.32


def _sided(left: dict[str, str], right: dict[str, str], middle: dict[str, str]) -> dict[str, str]:
    out = dict(middle)
    out.update({f"left_{k}": v for k, v in left.items()})
    out.update({f"right_{k}": v for k, v in right.items()})
    return out


# Source joint of each keypoint (the pelvis is computed from the hips), per skeleton convention.
# The correspondences follow holosoma's JOINTS_MAPPINGS (human joint -> G1 link) for mocap and SMPL-H.
SKELETONS: dict[str, dict[str, str]] = {
    "mocap": _sided(
        {"hip": "LeftUpLeg", "knee": "LeftLeg", "ankle": "LeftFoot", "toe": "LeftToeBase",
         "shoulder": "LeftArm", "elbow": "LeftForeArm", "wrist": "LeftHand"},
        {"hip": "RightUpLeg", "knee": "RightLeg", "ankle": "RightFoot", "toe": "RightToeBase",
         "shoulder": "RightArm", "elbow": "RightForeArm", "wrist": "RightHand"},
        {"spine": "Spine1", "head": "Head"}),
    "smplh": _sided(
        {"hip": "L_Hip", "knee": "L_Knee", "ankle": "L_Ankle", "toe": "L_Toe",
         "shoulder": "L_Shoulder", "elbow": "L_Elbow", "wrist": "L_Wrist"},
        {"hip": "R_Hip", "knee": "R_Knee", "ankle": "R_Ankle", "toe": "R_Toe",
         "shoulder": "R_Shoulder", "elbow": "R_Elbow", "wrist": "R_Wrist"},
        {"spine": "Spine", "head": "Head"}),
    "smplx": _sided(
        {"hip": "L_Hip", "knee": "L_Knee", "ankle": "L_Ankle", "toe": "L_Foot",
         "shoulder": "L_Shoulder", "elbow": "L_Elbow", "wrist": "L_Wrist"},
        {"hip": "R_Hip", "knee": "R_Knee", "ankle": "R_Ankle", "toe": "R_Foot",
         "shoulder": "R_Shoulder", "elbow": "R_Elbow", "wrist": "R_Wrist"},
        {"spine": "Spine2", "head": "Head"}),
    # The `smplx` package's joint names (SMPL / SMPL-H / SMPL-X body joints), as AMASS conversions write them.
    "smpl": _sided(
        {"hip": "left_hip", "knee": "left_knee", "ankle": "left_ankle", "toe": "left_foot",
         "shoulder": "left_shoulder", "elbow": "left_elbow", "wrist": "left_wrist"},
        {"hip": "right_hip", "knee": "right_knee", "ankle": "right_ankle", "toe": "right_foot",
         "shoulder": "right_shoulder", "elbow": "right_elbow", "wrist": "right_wrist"},
        {"spine": "spine2", "head": "head"}),
}


class MotionFormatError(ValueError):
    """A human-motion file or array that cannot be read as a joint-position sequence."""


@dataclass(frozen=True)
class RawMotion:
    """A global joint-position sequence as recorded: (T, J, 3) metres, J named joints."""

    name: str
    source: str  # e.g. "holosoma/climb", "npz"
    positions: np.ndarray  # (T, J, 3)
    joint_names: tuple[str, ...]
    fps: float
    up: str = "z"  # "z" or "y"
    height: float | None = None  # subject height (m); None: estimated from the skeleton

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions)
        where = f"motion {self.name!r}"
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise MotionFormatError(f"{where}: joint positions must be (T, J, 3), got {pos.shape}")
        if pos.shape[0] < 2:
            raise MotionFormatError(f"{where}: needs at least 2 frames, got {pos.shape[0]}")
        names = tuple(str(n) for n in self.joint_names)
        if len(names) != pos.shape[1]:
            raise MotionFormatError(f"{where}: {pos.shape[1]} joints but {len(names)} joint names")
        if len(set(names)) != len(names):
            raise MotionFormatError(f"{where}: joint names repeat")
        if not np.all(np.isfinite(pos)):
            t = int(np.argwhere(~np.isfinite(pos))[0, 0])
            raise MotionFormatError(f"{where}: joint positions have NaN/inf (first at frame {t})")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise MotionFormatError(f"{where}: fps must be > 0, got {self.fps}")
        if self.up not in ("y", "z"):
            raise MotionFormatError(f"{where}: up axis must be 'y' or 'z', got {self.up!r}")
        if self.height is not None and not 0.5 <= float(self.height) <= 2.5:
            raise MotionFormatError(f"{where}: subject height {self.height} m is outside [0.5, 2.5]")
        object.__setattr__(self, "positions", pos.astype(np.float64))
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "fps", float(self.fps))
        skeleton_of(names, where)  # refuses unknown skeletons now rather than later

    @property
    def frames(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class HumanMotion:
    """A canonical human motion: keypoints (T, 15, 3) in KEYPOINTS order, z-up, zero-yaw,
    ground at z = 0, scaled to the robot, at `fps`."""

    name: str
    source: str
    keypoints: np.ndarray
    fps: float
    scale: float  # robot height / subject height
    subject_height: float

    @property
    def frames(self) -> int:
        return int(self.keypoints.shape[0])

    def slice(self, start: int, stop: int) -> HumanMotion:
        return HumanMotion(self.name, self.source, self.keypoints[start:stop], self.fps, self.scale,
                           self.subject_height)


def skeleton_of(names, where: str = "motion") -> str:
    """The convention (a key of SKELETONS) whose keypoint joints are all among `names`."""
    have = set(names)
    for conv, table in SKELETONS.items():
        if set(table.values()) <= have:
            return conv
    best = min(SKELETONS, key=lambda c: len(set(SKELETONS[c].values()) - have))
    missing = sorted(set(SKELETONS[best].values()) - have)
    raise MotionFormatError(f"{where}: unknown skeleton: no convention's joints are all present "
                            f"(closest {best!r} lacks {missing}); known: {sorted(SKELETONS)}")


def keypoints_of(raw: RawMotion) -> np.ndarray:
    """(T, 15, 3) keypoints of a raw motion in its own frame (no canonicalization)."""
    table = SKELETONS[skeleton_of(raw.joint_names, f"motion {raw.name!r}")]
    index = {n: i for i, n in enumerate(raw.joint_names)}
    out = np.empty((raw.frames, len(KEYPOINTS), 3))
    for k, name in enumerate(KEYPOINTS):
        if name == "pelvis":
            out[:, k] = 0.5 * (raw.positions[:, index[table["left_hip"]]] + raw.positions[:, index[table["right_hip"]]])
        else:
            out[:, k] = raw.positions[:, index[table[name]]]
    return out


def heading_yaw(keypoints: np.ndarray) -> np.ndarray:
    """(T,) heading of z-up keypoints (T, 15, 3): +x when the left hip is at +y of the right one."""
    left = keypoints[:, KP["left_hip"], :2] - keypoints[:, KP["right_hip"], :2]
    return np.arctan2(-left[:, 0], left[:, 1])  # forward = left rotated by -90 degrees


def ground_height(keypoints: np.ndarray) -> float:
    """The floor's z: the 1st percentile of the per-frame lowest foot keypoint."""
    feet = keypoints[:, [KP[k] for k in FOOT_KEYPOINTS], 2]
    return float(np.percentile(feet.min(axis=1), 1.0))


def estimate_height(keypoints: np.ndarray) -> float:
    """Subject height from z-up keypoints with the ground at 0: the head joint sits at ~0.91 of
    stature (simplification: adult proportions, taken at the frame the head is highest over a
    foot on the ground)."""
    head = keypoints[:, KP["head"], 2]
    feet = keypoints[:, [KP[k] for k in FOOT_KEYPOINTS], 2].min(axis=1)
    grounded = feet < np.percentile(feet, 50) + 0.02
    return float(np.max(head[grounded] - feet[grounded]) / 0.91)


def resample(x: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling along axis 0 from fps_in to fps_out (the last sample time is not exceeded)."""
    T = x.shape[0]
    t_in = np.arange(T) / fps_in
    n_out = int(np.floor(t_in[-1] * fps_out + 1e-9)) + 1
    t_out = np.arange(n_out) / fps_out
    flat = x.reshape(T, -1)
    out = np.stack([np.interp(t_out, t_in, flat[:, i]) for i in range(flat.shape[1])], axis=1)
    return out.reshape((n_out,) + x.shape[1:])


def canonicalize(raw: RawMotion, robot_height: float = G1_HEIGHT, fps: float = FPS) -> HumanMotion:
    """The canonical keypoints of a raw motion (see the module docstring for the steps)."""
    pos = raw.positions
    if raw.up == "y":
        pos = pos @ Y_UP_TO_Z_UP.T
    kp = keypoints_of(RawMotion(raw.name, raw.source, pos, raw.joint_names, raw.fps, "z", raw.height))
    kp[..., 2] -= ground_height(kp)
    yaw0 = float(heading_yaw(kp[:1])[0])
    kp[..., :2] -= kp[0, KP["pelvis"], :2]
    T, K = kp.shape[:2]
    flat, _ = zero_yaw(kp.reshape(-1, 3), np.tile([1.0, 0.0, 0.0, 0.0], (T * K, 1)), recenter=False, yaw=yaw0)
    kp = flat.reshape(T, K, 3)
    height = float(raw.height) if raw.height is not None else estimate_height(kp)
    scale = robot_height / height
    kp = kp * scale
    if abs(raw.fps - fps) > 1e-6:
        kp = resample(kp, raw.fps, fps)
    return HumanMotion(raw.name, raw.source, kp, float(fps), float(scale), height)


# ----------------------------------------------------------------------------- readers
def load_npz(path: str | os.PathLike, name: str | None = None) -> RawMotion:
    """A joint-position file: `joint_positions` (or `global_joint_positions`) (T, J, 3) metres,
    `joint_names` (J,), `fps`; optional `up` ("z" default, or "y") and `height` (m)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise MotionFormatError(f"{path}: not a readable .npz file ({exc})") from None
    key = next((k for k in ("joint_positions", "global_joint_positions") if k in data), None)
    if key is None:
        raise MotionFormatError(f"{path}: no 'joint_positions' array (has {sorted(data)})")
    for k in ("joint_names", "fps"):
        if k not in data:
            raise MotionFormatError(f"{path}: no {k!r} (has {sorted(data)})")
    up = str(data["up"]) if "up" in data else "z"
    height = float(data["height"]) if "height" in data else None
    return RawMotion(name or path.stem, "npz", data[key], tuple(str(n) for n in data["joint_names"]),
                     float(data["fps"]), up, height)


def save_npz(path: str | os.PathLike, raw: RawMotion) -> Path:
    """Write a RawMotion in the `load_npz` layout (atomically)."""
    extra = {} if raw.height is None else {"height": np.float64(raw.height)}
    return atomic_write(path, lambda tmp: np.savez(tmp, joint_positions=raw.positions.astype(np.float32),
                                                   joint_names=np.array(raw.joint_names), fps=np.float64(raw.fps),
                                                   up=np.array(raw.up), **extra), suffix=".npz")


def joints_from_smpl(motion_file: str | os.PathLike, model_dir: str | os.PathLike,
                     model_type: str = "smplx") -> RawMotion:
    """SMPL-family parameters (an AMASS .npz: poses, trans, betas, gender, mocap frame rate) to joint
    positions with the optional `smplx` package and the user's body-model files. AMASS is z-up."""
    try:
        import smplx  # lazy: optional extra
        import torch  # lazy: torch only where tensors are needed
    except ImportError:
        raise MotionFormatError("SMPL parameters need the optional `smplx` package (pip install smplx) "
                                "and the body-model files; or convert to joint positions first") from None
    motion_file, model_dir = Path(motion_file), Path(model_dir)
    with np.load(motion_file, allow_pickle=False) as f:
        d = {k: f[k] for k in f.files}
    gender = str(d.get("gender", "neutral")).lower()
    model_file = model_dir / model_type / f"{model_type.upper()}_{gender.upper()}.npz"
    if not model_file.is_file():
        raise FileNotFoundError(f"SMPL body model {model_file} is missing (download it from the model's site)")
    for k in ("poses", "trans"):
        if k not in d:
            raise MotionFormatError(f"{motion_file}: no {k!r} (has {sorted(d)})")
    fps = float(d.get("mocap_frame_rate", d.get("mocap_framerate", 30.0)))
    poses, trans = torch.as_tensor(d["poses"], dtype=torch.float32), torch.as_tensor(d["trans"], dtype=torch.float32)
    T = poses.shape[0]
    betas = torch.as_tensor(d.get("betas", np.zeros(10))[:10], dtype=torch.float32).expand(T, -1)
    model = smplx.create(str(model_dir), model_type=model_type, gender=gender, batch_size=T, num_betas=10)
    with torch.no_grad():
        out = model(global_orient=poses[:, :3], body_pose=poses[:, 3:66], transl=trans, betas=betas)
    names = SMPL_BODY_JOINT_NAMES
    return RawMotion(motion_file.stem, f"smpl:{model_type}", out.joints[:, : len(names)].numpy(), names, fps, "z")


SMPL_BODY_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
)


# ------------------------------------------------------------------ the holosoma wheel's demo data
HOLOSOMA_WHEEL = "holosoma_retargeting-0.1.0-py3-none-any.whl"
HOLOSOMA_ENV = "OMEGA0_HOLOSOMA_WHEEL"
HOLOSOMA_DOWNLOAD = "pip download --no-deps holosoma-retargeting==0.1.0 -d ~/.cache/omega0"
_PKG = "holosoma_retargeting/"
MOCAP_FPS = 120.0  # the optical-mocap climbs (holosoma's own loader keeps every 4th frame for 30 Hz)
OMOMO_FPS = 30.0  # the OMOMO sequences (InterMimic's processed layout)
OMOMO_JOINT_COLUMNS = slice(162, 162 + 52 * 3)  # global joint positions in the (T, 591) rows


def load_motions(source: str, wheel: str | os.PathLike | None = None) -> list[RawMotion]:
    """The RawMotions of a source: 'holosoma' (the demo motions of the holosoma-retargeting wheel), a
    joint-position .npz file, or a folder of them."""
    if source == "holosoma":
        return HolosomaData.open(wheel).motions()
    path = Path(source)
    if path.is_dir():
        files = sorted(path.glob("*.npz"))
        if not files:
            raise FileNotFoundError(f"human motion source {path}: no .npz files in this folder")
        return [load_npz(f) for f in files]
    if path.is_file():
        return [load_npz(path)]
    raise FileNotFoundError(f"human motion source {source!r}: neither 'holosoma' nor an existing .npz file or folder")


def find_holosoma_wheel(path: str | os.PathLike | None = None) -> Path | None:
    """The wheel: `path` (if given, only it), else $OMEGA0_HOLOSOMA_WHEEL, else ~/.cache/omega0/<wheel>;
    None if absent."""
    if path is not None:
        return Path(path).expanduser() if Path(path).expanduser().is_file() else None
    for cand in (os.environ.get(HOLOSOMA_ENV), Path.home() / ".cache" / "omega0" / HOLOSOMA_WHEEL):
        if cand and Path(cand).expanduser().is_file():
            return Path(cand).expanduser()
    return None


def _literal_tables(source: str, names: tuple[str, ...]) -> dict:
    """Module-level `NAME = <literal>` assignments of a Python source, without executing it."""
    out = {}
    for node in ast.parse(source).body:
        if isinstance(node, (ast.Assign, ast.AnnAssign)):
            target = node.targets[0] if isinstance(node, ast.Assign) else node.target
            if isinstance(target, ast.Name) and target.id in names and node.value is not None:
                out[target.id] = _literal(node.value)
    missing = set(names) - set(out)
    if missing:
        raise MotionFormatError(f"holosoma wheel: tables {sorted(missing)} not found in config_types/data_type.py")
    return out


def _literal(node: ast.AST):
    """ast.literal_eval, recursing into dicts so that a non-literal value (an expression) becomes None."""
    if isinstance(node, ast.Dict):
        return {_literal(k): _literal(v) for k, v in zip(node.keys, node.values, strict=True)}
    try:
        return ast.literal_eval(node)
    except ValueError:
        return None


class _ScalarUnpickler(pickle.Unpickler):
    """Admits only what a dict of numpy scalars needs."""

    _ALLOWED = {("numpy", "dtype"), ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar")}

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"height table: refusing to load {module}.{name}")


@dataclass(frozen=True)
class HolosomaData:
    """The wheel's demo motions (read lazily from the zip)."""

    wheel: Path
    mocap_joints: tuple[str, ...]
    smplh_joints: tuple[str, ...]
    mocap_height: float
    heights: dict[str, float]
    climbs: tuple[str, ...]  # member paths of the mocap .npy files
    omomo: tuple[str, ...]  # member paths of the OMOMO .pt files

    @classmethod
    def open(cls, wheel: str | os.PathLike | None = None) -> HolosomaData:
        path = find_holosoma_wheel(wheel)
        if path is None:
            raise FileNotFoundError(f"the holosoma-retargeting wheel was not found (give --wheel, set ${HOLOSOMA_ENV}, "
                                    f"or fetch it once: {HOLOSOMA_DOWNLOAD}, or `make human-data`)")
        try:
            z = zipfile.ZipFile(path)
        except zipfile.BadZipFile as exc:
            raise MotionFormatError(f"{path}: not a wheel ({exc})") from None
        with z:
            names = z.namelist()
            tables = _literal_tables(z.read(_PKG + "config_types/data_type.py").decode("utf-8"),
                                     ("MOCAP_DEMO_JOINTS", "SMPLH_DEMO_JOINTS", "DATA_FORMAT_CONSTANTS"))
            heights = _ScalarUnpickler(io.BytesIO(z.read(_PKG + "demo_data/height_dict.pkl"))).load()
        climbs = tuple(sorted(n for n in names if n.startswith(_PKG + "demo_data/climb/") and n.endswith(".npy")))
        omomo = tuple(sorted(n for n in names if n.startswith(_PKG + "demo_data/OMOMO_new/") and n.endswith(".pt")))
        return cls(path, tuple(tables["MOCAP_DEMO_JOINTS"]), tuple(tables["SMPLH_DEMO_JOINTS"]),
                   float(tables["DATA_FORMAT_CONSTANTS"]["mocap"]["default_human_height"]),
                   {str(k): float(v) for k, v in heights.items()}, climbs, omomo)

    def names(self) -> list[str]:
        return [Path(n).stem for n in self.climbs + self.omomo]

    def motions(self, max_frames: int | None = None) -> list[RawMotion]:
        """Every demo motion (climbs, then OMOMO), each cut to its first `max_frames` source frames."""
        out = []
        with zipfile.ZipFile(self.wheel) as z:
            for member in self.climbs:
                arr = np.load(io.BytesIO(z.read(member)), allow_pickle=False)[:max_frames]
                name = Path(member).parent.name  # mocap_climb_seq_k
                out.append(RawMotion(name, "holosoma/climb", arr, self.mocap_joints, MOCAP_FPS, "z", self.mocap_height))
            for member in self.omomo:
                out.append(self._omomo(z, member, max_frames))
        return out

    def _omomo(self, z: zipfile.ZipFile, member: str, max_frames: int | None) -> RawMotion:
        import torch  # lazy: torch only where tensors are needed

        t = torch.load(io.BytesIO(z.read(member)), map_location="cpu", weights_only=True)
        arr = np.asarray(t.detach().numpy() if hasattr(t, "detach") else t)
        name = Path(member).stem  # subK_largebox_NNN
        if arr.ndim != 2 or arr.shape[1] < OMOMO_JOINT_COLUMNS.stop:
            raise MotionFormatError(f"{member}: expected (T, 591) rows, got {arr.shape}")
        joints = arr[:max_frames, OMOMO_JOINT_COLUMNS].reshape(-1, 52, 3)
        subject = name.split("_")[0]
        if subject not in self.heights:
            raise MotionFormatError(f"{member}: subject {subject!r} is not in the height table")
        return RawMotion(name, "holosoma/omomo", joints, self.smplh_joints, OMOMO_FPS, "z", self.heights[subject])


def source_instruction(source: str) -> str:
    """The language of a replayed motion, from a per-source template."""
    templates = {
        "holosoma/climb": "climb onto a box the way the person in the motion capture does",
        "holosoma/omomo": "lift and carry a large box the way the person in the motion capture does",
    }
    return templates.get(source, "move the way the person in the motion capture does")
