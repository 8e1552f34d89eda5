"""Household scene primitives built in code with ``mujoco.MjSpec``.

:func:`new_scene` returns a spec with the G1 FIRST (pelvis = body 1), a floor, lights without
shadows and a fixed exo RGB-D camera; the ``add_*`` functions add furniture and objects and return
small frozen records of the names tasks query (cell regions, drawer joint, door hinge, handles).

Metadata travels inside the model as MuJoCo custom text elements named ``omega0:<kind>:<name>``
(kinds: ``graspable`` bodies, ``stain`` geoms, ``wiper`` geoms), so :class:`omega0.sim.world.World`
needs nothing but the spec. Regions (:class:`Region`) are boxes, optionally attached to a body (a
drawer's inside moves with the drawer); ``World.in_region`` tests points against them.

Collision bits: static furniture conaffinity=1 (the kinematic robot passes through it); movable
parts and objects conaffinity=1|2 (the robot pushes them). See :mod:`omega0.sim.robot`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import mujoco
import numpy as np

from omega0.sim import robot as robot_mod

STATIC = dict(contype=1, conaffinity=1)
MOVABLE = dict(contype=1, conaffinity=1 | robot_mod.ROBOT_BIT)
VISUAL = dict(contype=0, conaffinity=0)
# Joint stops of drawers and doors are stiffer than the grasp weld: a hand pulling past a stop
# stretches its weld (and lets go) instead of dragging the drawer through the stop.
HARD_LIMIT = dict(solref_limit=[0.002, 1.0], solimp_limit=[0.99, 0.999, 0.001, 0.5, 2.0])
META_PREFIX = "omega0"
EXO_CAMERA = "exo"

WOOD = (0.55, 0.40, 0.25, 1.0)
WHITE = (0.92, 0.92, 0.90, 1.0)
STEEL = (0.75, 0.77, 0.80, 1.0)


@dataclass(frozen=True)
class SceneConfig:
    """Room and physics settings shared by every scene."""

    timestep: float = 1.0 / 240.0
    room_half: float = 4.0  # floor half size (m)
    exo_pos: tuple[float, float, float] = (2.2, -1.6, 1.9)
    exo_lookat: tuple[float, float, float] = (0.6, 0.0, 0.7)
    exo_fovy: float = 60.0
    robot: robot_mod.RobotConfig = robot_mod.RobotConfig()

    def __post_init__(self) -> None:
        if not 0 < self.timestep <= 0.01:
            raise ValueError(f"SceneConfig.timestep must be in (0, 0.01] s, got {self.timestep}")


@dataclass(frozen=True)
class Region:
    """An axis-aligned box (in ``body``'s frame when given, else in the world frame)."""

    name: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    body: str | None = None


@dataclass(frozen=True)
class Furniture:
    name: str
    body: str
    top: Region | None = None  # the surface things are put on (a region just above it)
    regions: dict[str, Region] = field(default_factory=dict)  # named cells / insides


@dataclass(frozen=True)
class Articulated:
    """A drawer or a hinged door: the moving body, its joint, the handle."""

    name: str
    body: str
    joint: str
    handle_geom: str
    joint_range: tuple[float, float]
    inside: Region | None = None  # what the drawer / appliance contains


@dataclass(frozen=True)
class Item:
    """A free rigid object (fruit, garbage, tool, cloth)."""

    name: str
    body: str
    joint: str
    geom: str
    kind: str
    size: tuple[float, ...]


@dataclass(frozen=True)
class Stain:
    name: str
    geom: str
    pos: tuple[float, float, float]
    radius: float


def _quat_yaw(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _meta(spec: mujoco.MjSpec, kind: str, name: str, **data) -> None:
    spec.add_text(name=f"{META_PREFIX}:{kind}:{name}", data=json.dumps(data) if data else "{}")


def mark_graspable(spec: mujoco.MjSpec, body: str) -> None:
    """Let the hands weld ``body`` (a free object, or a door/drawer body: held by position only)."""
    _meta(spec, "graspable", body)


def mark_wiper(spec: mujoco.MjSpec, geom: str) -> None:
    """Let ``geom`` clean stains it slides over (a cloth, a brush head, a mop head)."""
    _meta(spec, "wiper", geom)


def _box(body, name, pos, half, rgba, bits=STATIC, **kw):
    return body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(pos), size=list(half),
                         rgba=list(rgba), **bits, **kw)


def look_at_xyaxes(pos, target, up=(0.0, 0.0, 1.0)) -> list[float]:
    """MuJoCo camera ``xyaxes`` for a camera at ``pos`` looking at ``target``."""
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-6:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    upv = np.cross(right, fwd)
    return right.tolist() + upv.tolist()


def new_scene(config: SceneConfig = SceneConfig()) -> mujoco.MjSpec:
    """A room with the G1 attached first, a floor, shadowless lights and the exo camera."""
    spec = robot_mod.build_robot_spec(config.robot)
    spec.modelname = "omega0_household"
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    vis = spec.visual
    vis.quality.shadowsize = 0
    vis.quality.offsamples = 0
    vis.map.znear = 0.01
    vis.map.zfar = 20.0
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.45, 0.45, 0.45]
    vis.headlight.specular = [0.0, 0.0, 0.0]
    spec.add_texture(name="floor_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.62, 0.58, 0.52], rgb2=[0.52, 0.48, 0.43], width=64, height=64)
    floor_mat = spec.add_material(name="floor_mat", texrepeat=[8, 8], reflectance=0.0)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_tex"
    w = spec.worldbody
    h = config.room_half
    w.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[h, h, 0.05], material="floor_mat", **STATIC)
    for i, (pos, half) in enumerate((((h, 0, 1.2), (0.02, h, 1.2)), ((-h, 0, 1.2), (0.02, h, 1.2)),
                                     ((0, h, 1.2), (h, 0.02, 1.2)), ((0, -h, 1.2), (h, 0.02, 1.2)))):
        _box(w, f"wall_{i}", pos, half, (0.85, 0.84, 0.80, 1.0), bits=VISUAL)
    w.add_light(name="sun", pos=[0, 0, 3.5], dir=[0.2, 0.3, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                castshadow=False, diffuse=[0.55, 0.55, 0.55], specular=[0, 0, 0])
    add_exo_camera(spec, config.exo_pos, config.exo_lookat, config.exo_fovy)
    return spec


def add_exo_camera(spec: mujoco.MjSpec, pos, lookat, fovy: float = 60.0, name: str = EXO_CAMERA) -> str:
    """Fix (or move, if it exists) the room's exo RGB-D camera."""
    existing = [c for c in spec.cameras if c.name == name]
    cam = existing[0] if existing else spec.worldbody.add_camera(name=name)
    cam.pos = list(pos)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = look_at_xyaxes(pos, lookat)
    cam.fovy = fovy
    return name


def add_table(spec, name, pos, yaw=0.0, size=(0.8, 0.6), height=0.75, rgba=WOOD) -> Furniture:
    """A table: top + 4 legs. ``size`` is the full top (x, y) extent; ``top`` spans the surface."""
    sx, sy = size[0] / 2, size[1] / 2
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    _box(b, f"{name}_top", (0, 0, height - 0.02), (sx, sy, 0.02), rgba)
    for i, (lx, ly) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _box(b, f"{name}_leg{i}", (lx * (sx - 0.04), ly * (sy - 0.04), (height - 0.04) / 2),
             (0.025, 0.025, (height - 0.04) / 2), rgba)
    top = Region(f"{name}_top", (0.0, 0.0, height + 0.1), (sx, sy, 0.1), body=name)
    return Furniture(name, name, top=top)


def add_shelf(spec, name, pos, yaw=0.0, rows=3, cols=2, cell=(0.35, 0.32), depth=0.35, base=0.3,
              rgba=WOOD, row_names=None, col_names=None) -> Furniture:
    """A closet/shelf with ``rows`` x ``cols`` open cells facing -x of its frame.

    Cells are named ``{name}_{row}_{col}`` with row/col names (default "bottom/middle/top",
    "left/right" seen from the front) and exposed as regions (inside each cell).
    """
    row_names = row_names or (["bottom", "middle", "top"] if rows == 3 else [f"r{i}" for i in range(rows)])
    col_names = col_names or (["left", "right"] if cols == 2 else [f"c{j}" for j in range(cols)])
    if len(row_names) != rows or len(col_names) != cols:
        raise ValueError(f"add_shelf {name!r}: {rows} rows x {cols} cols need as many row/col names")
    cw, ch = cell
    t = 0.015
    width, height = cols * cw, rows * ch
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    _box(b, f"{name}_back", (depth / 2, 0, base + height / 2), (t, width / 2, height / 2), rgba)
    _box(b, f"{name}_plinth", (0, 0, base / 2), (depth / 2, width / 2, base / 2), rgba)
    for r in range(rows + 1):
        _box(b, f"{name}_board{r}", (0, 0, base + r * ch), (depth / 2, width / 2, t), rgba)
    for c in range(cols + 1):
        _box(b, f"{name}_side{c}", (0, -width / 2 + c * cw, base + height / 2), (depth / 2, t, height / 2), rgba)
    regions = {}
    for r in range(rows):
        for c in range(cols):
            # seen from the front (looking along +x of the shelf), "left" is +y
            cy = width / 2 - (c + 0.5) * cw
            cz = base + r * ch + ch / 2
            key = f"{name}_{row_names[r]}_{col_names[c]}"
            regions[key] = Region(key, (0.0, cy, cz), (depth / 2 - t, cw / 2 - t, ch / 2 - t), body=name)
    return Furniture(name, name, regions=regions)


def add_drawer(spec, name, pos, yaw=0.0, size=(0.45, 0.5, 0.18), height=0.55, travel=0.3, rgba=WHITE) -> Articulated:
    """A cabinet with one drawer (slide joint) opening along -x of its frame; handle on the front."""
    dx, dy, dz = size[0] / 2, size[1] / 2, size[2] / 2
    t = 0.012
    cab = spec.worldbody.add_body(name=f"{name}_cabinet", pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    zc = height - dz - t
    _box(cab, f"{name}_cab_top", (0, 0, height - t / 2), (dx + t, dy + t, t / 2), rgba)
    _box(cab, f"{name}_cab_bottom", (0, 0, (zc - dz) / 2), (dx + t, dy + t, (zc - dz) / 2), rgba)
    _box(cab, f"{name}_cab_back", (dx + t / 2, 0, zc), (t / 2, dy + t, dz + t), rgba)
    for s in (-1, 1):
        _box(cab, f"{name}_cab_side{'lr'[s > 0]}", (0, s * (dy + t / 2), zc), (dx + t, t / 2, dz + t), rgba)
    drawer = cab.add_body(name=name, pos=[0, 0, zc])
    drawer.add_joint(name=f"{name}_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0], range=[0, travel],
                     damping=25.0, armature=0.2, **HARD_LIMIT)
    col = (0.8, 0.78, 0.72, 1.0)
    _box(drawer, f"{name}_floor", (0, 0, -dz + t / 2), (dx - t, dy - 2 * t, t / 2), col, bits=MOVABLE, density=300)
    _box(drawer, f"{name}_front", (-dx + t / 2, 0, 0), (t / 2, dy - t, dz - t / 2), col, bits=MOVABLE, density=300)
    _box(drawer, f"{name}_rear", (dx - 1.5 * t, 0, -dz / 3), (t / 2, dy - 2 * t, dz * 2 / 3 - t / 2), col, bits=MOVABLE,
         density=300)
    for s in (-1, 1):
        _box(drawer, f"{name}_wall{'lr'[s > 0]}", (0, s * (dy - 1.5 * t), -dz / 3), (dx - t, t / 2, dz * 2 / 3 - t / 2),
             col, bits=MOVABLE, density=300)
    handle = f"{name}_handle"
    _box(drawer, handle, (-dx - 0.025, 0, 0), (0.015, 0.08, 0.012), STEEL, bits=MOVABLE, density=300)
    _meta(spec, "graspable", name)
    inside = Region(f"{name}_inside", (0.0, 0.0, -dz / 2 + 0.02), (dx - 2 * t, dy - 3 * t, dz / 2), body=name)
    return Articulated(name, name, f"{name}_slide", handle, (0.0, travel), inside=inside)


def add_appliance(spec, name, kind="fridge", pos=(0, 0), yaw=0.0, size=None, rgba=None,
                  door_range=(0.0, 1.9)) -> Articulated:
    """A box appliance (``fridge`` or ``washer``) open to -x, closed by a door on a vertical hinge.

    The hinge is on the +y edge of the front (the door swings toward +y/-x); the handle is on the
    door's free edge. ``inside`` is the shelf space (fridge: the middle shelf; washer: the drum).
    """
    if kind not in ("fridge", "washer"):
        raise ValueError(f"add_appliance {name!r}: kind must be 'fridge' or 'washer', got {kind!r}")
    size = size or ((0.55, 0.6, 1.5) if kind == "fridge" else (0.55, 0.6, 0.85))
    rgba = rgba or (WHITE if kind == "fridge" else (0.85, 0.87, 0.9, 1.0))
    dx, dy, dz = size[0] / 2, size[1] / 2, size[2] / 2
    t = 0.02
    body = spec.worldbody.add_body(name=f"{name}_box", pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    _box(body, f"{name}_top", (0, 0, size[2] - t / 2), (dx, dy, t / 2), rgba)
    _box(body, f"{name}_bottom", (0, 0, 0.05), (dx, dy, 0.05), rgba)
    _box(body, f"{name}_back", (dx - t / 2, 0, dz), (t / 2, dy, dz), rgba)
    for s in (-1, 1):
        _box(body, f"{name}_side{'lr'[s > 0]}", (0, s * (dy - t / 2), dz), (dx, t / 2, dz), rgba)
    if kind == "fridge":
        shelf_z = 0.85
        _box(body, f"{name}_shelf", (0, 0, shelf_z), (dx - t, dy - t, 0.01), (0.8, 0.9, 0.95, 1.0))
        inside = Region(f"{name}_inside", (0.0, 0.0, shelf_z + 0.16), (dx - 2 * t, dy - 2 * t, 0.15),
                        body=f"{name}_box")
    else:
        inside = Region(f"{name}_inside", (0.0, 0.0, 0.1 + (size[2] - 0.1) / 2),
                        (dx - 2 * t, dy - 2 * t, (size[2] - 0.2) / 2), body=f"{name}_box")
    door = body.add_body(name=f"{name}_door", pos=[-dx - 0.015, dy, 0.0])
    hinge = f"{name}_hinge"
    door.add_joint(name=hinge, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1], range=list(door_range),
                   damping=1.5, armature=0.05, **HARD_LIMIT)
    zlo = 0.1
    _box(door, f"{name}_door_panel", (0, -dy, zlo + (size[2] - zlo) / 2), (0.015, dy, (size[2] - zlo) / 2), rgba,
         bits=MOVABLE, density=200)
    handle = f"{name}_handle"
    hz = 1.0 if kind == "fridge" else 0.6
    _box(door, handle, (-0.04, -2 * dy + 0.06, hz), (0.012, 0.012, 0.09), STEEL, bits=MOVABLE, density=200)
    _meta(spec, "graspable", f"{name}_door")
    return Articulated(name, f"{name}_door", hinge, handle, tuple(door_range), inside=inside)


def add_bed(spec, name, pos, yaw=0.0, size=(2.0, 1.4), height=0.5) -> Furniture:
    sx, sy = size[0] / 2, size[1] / 2
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    _box(b, f"{name}_frame", (0, 0, (height - 0.15) / 2), (sx, sy, (height - 0.15) / 2), WOOD)
    _box(b, f"{name}_mattress", (0, 0, height - 0.075), (sx - 0.02, sy - 0.02, 0.075), (0.85, 0.85, 0.95, 1.0))
    _box(b, f"{name}_pillow", (sx - 0.25, 0, height + 0.05), (0.15, sy * 0.6, 0.05), WHITE, bits=VISUAL)
    top = Region(f"{name}_top", (0.0, 0.0, height + 0.1), (sx, sy, 0.1), body=name)
    return Furniture(name, name, top=top)


def add_basket(spec, name, pos, size=(0.36, 0.28), height=0.22, base_z=0.0, rgba=(0.6, 0.45, 0.25, 1.0), yaw=0.0,
               free: bool = False, mass: float = 0.4) -> Furniture:
    """An open box (basket or bin); ``regions["inside"]`` is its volume (it moves with the body).

    Fixed in place by default; ``free=True`` gives it a free joint, a handle bar across the top and
    makes it graspable (a bin carried in one hand).
    """
    sx, sy = size[0] / 2, size[1] / 2
    t = 0.01
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], base_z], quat=_quat_yaw(yaw))
    kw = dict(bits=MOVABLE, mass=mass / 6.0) if free else {}
    if free:
        b.add_freejoint(name=f"{name}_free")
    _box(b, f"{name}_bottom", (0, 0, t / 2), (sx, sy, t / 2), rgba, **kw)
    for s in (-1, 1):
        _box(b, f"{name}_wallx{'ab'[s > 0]}", (s * (sx - t / 2), 0, height / 2), (t / 2, sy, height / 2), rgba, **kw)
        _box(b, f"{name}_wally{'ab'[s > 0]}", (0, s * (sy - t / 2), height / 2), (sx, t / 2, height / 2), rgba, **kw)
    if free:
        b.add_geom(name=f"{name}_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                   fromto=[0, -sy, height + 0.06, 0, sy, height + 0.06],
                   size=[0.01, 0, 0], rgba=list(STEEL), mass=mass / 6.0, **MOVABLE)
        for s in (-1, 1):
            b.add_geom(name=f"{name}_post{'ab'[s > 0]}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                       fromto=[0, s * (sy - t), height, 0, s * (sy - t), height + 0.06], size=[0.008, 0, 0],
                       rgba=list(STEEL), mass=0.01, **MOVABLE)
        mark_graspable(spec, name)
    inside = Region(f"{name}_inside", (0.0, 0.0, height / 2 + 0.02), (sx - t, sy - t, height / 2 + 0.02), body=name)
    return Furniture(name, name, top=inside, regions={"inside": inside})


add_bin = add_basket

_ITEM_KINDS = {
    # kind: (geom type, size, rgba, mass kg)
    "apple": (mujoco.mjtGeom.mjGEOM_SPHERE, (0.04,), (0.8, 0.1, 0.1, 1.0), 0.18),
    "orange": (mujoco.mjtGeom.mjGEOM_SPHERE, (0.038,), (1.0, 0.55, 0.0, 1.0), 0.17),
    "banana": (mujoco.mjtGeom.mjGEOM_CAPSULE, (0.02, 0.07), (0.95, 0.85, 0.2, 1.0), 0.12),
    "pear": (mujoco.mjtGeom.mjGEOM_ELLIPSOID, (0.035, 0.035, 0.05), (0.7, 0.8, 0.2, 1.0), 0.17),
    "box": (mujoco.mjtGeom.mjGEOM_BOX, (0.04, 0.04, 0.04), (0.3, 0.5, 0.8, 1.0), 0.15),
    "cup": (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.035, 0.05), (0.2, 0.6, 0.7, 1.0), 0.12),
    "bottle": (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.03, 0.1), (0.2, 0.7, 0.3, 1.0), 0.3),
    "garbage": (mujoco.mjtGeom.mjGEOM_ELLIPSOID, (0.04, 0.03, 0.025), (0.6, 0.6, 0.55, 1.0), 0.05),
    "can": (mujoco.mjtGeom.mjGEOM_CYLINDER, (0.033, 0.06), (0.7, 0.2, 0.2, 1.0), 0.05),
    "towel": (mujoco.mjtGeom.mjGEOM_BOX, (0.12, 0.08, 0.015), (0.3, 0.6, 0.9, 1.0), 0.15),
    "cloth": (mujoco.mjtGeom.mjGEOM_BOX, (0.08, 0.06, 0.008), (0.9, 0.9, 0.3, 1.0), 0.05),
}


def item_kinds() -> list[str]:
    return sorted(_ITEM_KINDS)


def add_item(spec, name, kind, pos, yaw=0.0, size=None, rgba=None, mass=None, wiper=None) -> Item:
    """A free rigid object of a known ``kind`` (see :func:`item_kinds`) resting at ``pos`` (its center).

    Items are graspable; cloths and towels are also wipers (they clean stains they slide over).
    """
    if kind not in _ITEM_KINDS:
        import difflib  # lazy: difflib only here

        close = difflib.get_close_matches(kind, _ITEM_KINDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise KeyError(f"add_item {name!r}: unknown kind {kind!r}" + hint)
    gtype, dsize, drgba, dmass = _ITEM_KINDS[kind]
    size = tuple(size or dsize)
    b = spec.worldbody.add_body(name=name, pos=list(pos), quat=_quat_yaw(yaw))
    b.add_freejoint(name=f"{name}_free")
    geom = f"{name}_geom"
    gkw = dict(name=geom, type=gtype, size=list(size) + [0.0] * (3 - len(size)), rgba=list(rgba or drgba),
               mass=float(mass or dmass), friction=[1.0, 0.01, 0.001], **MOVABLE)
    if gtype in (mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        gkw["condim"] = 6  # rolling friction: fruit does not roll off tables forever
    if kind == "banana":
        gkw["quat"] = [0.7071068, 0.0, 0.7071068, 0.0]  # lying along x
    b.add_geom(**gkw)
    _meta(spec, "graspable", name)
    if wiper if wiper is not None else kind in ("cloth", "towel"):
        _meta(spec, "wiper", geom)
    return Item(name, name, f"{name}_free", geom, kind, size)


def add_tool(spec, name, kind, pos, yaw=0.0) -> Item:
    """Rigid tools: ``brush`` (handle + bristle block), ``mop`` (long pole + head), ``cloth``.

    The returned ``geom`` is the working part (a wiper); the grasp welds the whole body.
    """
    if kind == "cloth":
        return add_item(spec, name, "cloth", pos, yaw)
    if kind not in ("brush", "mop"):
        raise ValueError(f"add_tool {name!r}: kind must be 'brush', 'mop' or 'cloth', got {kind!r}")
    b = spec.worldbody.add_body(name=name, pos=list(pos), quat=_quat_yaw(yaw))
    b.add_freejoint(name=f"{name}_free")
    if kind == "brush":
        b.add_geom(name=f"{name}_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[-0.13, 0, 0.0, -0.03, 0, 0.0],
                   size=[0.012, 0, 0], rgba=[0.2, 0.2, 0.6, 1], mass=0.05, **MOVABLE)
        head = b.add_geom(name=f"{name}_head", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0.03, 0, -0.01],
                          size=[0.06, 0.03, 0.02], rgba=[0.9, 0.8, 0.3, 1], mass=0.08, **MOVABLE)
        size = (0.06, 0.03, 0.02)
    else:
        b.add_geom(name=f"{name}_pole", type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0.05, 0, 0, 1.2],
                   size=[0.012, 0, 0], rgba=[0.5, 0.5, 0.55, 1], mass=0.3, **MOVABLE)
        head = b.add_geom(name=f"{name}_head", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, 0.025],
                          size=[0.06, 0.16, 0.025], rgba=[0.2, 0.6, 0.9, 1], mass=0.2, **MOVABLE)
        size = (0.06, 0.16, 0.025)
    _meta(spec, "graspable", name)
    _meta(spec, "wiper", head.name)
    return Item(name, name, f"{name}_free", head.name, kind, size)


def add_stain(spec, name, pos, radius=0.05, rgba=(0.35, 0.22, 0.1, 0.9)) -> Stain:
    """A removable mark: a thin disc (no collision) whose alpha drops as a wiper slides over it.

    ``pos`` is the surface point (world frame). ``World.stain_level(name)`` is 1 (dirty) .. 0 (clean).
    """
    geom = f"{name}_stain"
    spec.worldbody.add_geom(name=geom, type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[pos[0], pos[1], pos[2] + 0.001],
                            size=[radius, 0.001, 0], rgba=list(rgba), **VISUAL)
    _meta(spec, "stain", geom, radius=radius)
    return Stain(name, geom, tuple(float(p) for p in pos), radius)


def add_marker(spec, name, pos, radius=0.05, rgba=(0.2, 0.8, 0.2, 0.6)) -> str:
    """A flat coloured disc on the floor or a surface (a place target); no collision."""
    geom = f"{name}_marker"
    spec.worldbody.add_geom(name=geom, type=mujoco.mjtGeom.mjGEOM_CYLINDER, pos=[pos[0], pos[1], pos[2] + 0.001],
                            size=[radius, 0.001, 0], rgba=list(rgba), **VISUAL)
    return geom


def add_block(spec, name, pos, half, yaw=0.0, rgba=WHITE) -> Furniture:
    """A static box (a raised floor, a plinth): ``pos`` is its bottom centre, ``half`` its half extents.

    ``top`` is a region just above its upper face.
    """
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], pos[2] if len(pos) > 2 else 0.0], quat=_quat_yaw(yaw))
    _box(b, f"{name}_geom", (0, 0, half[2]), half, rgba)
    top = Region(f"{name}_top", (0.0, 0.0, 2 * half[2] + 0.1), (half[0], half[1], 0.1), body=name)
    return Furniture(name, name, top=top)


def add_tool_holder(spec, name, pos, yaw=0.0, clips=(0.45, 0.95), gap=0.022, rgba=STEEL) -> Furniture:
    """A floor stand for a long tool (a mop): a post behind (+x) with U-clips at the ``clips`` heights,
    open to -x.

    A pole standing at ``pos`` inside the clips (``gap`` from its axis to each side) stays upright; it
    leaves them only toward -x of the holder's frame (pulled out toward the robot).
    """
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], 0.0], quat=_quat_yaw(yaw))
    t = 0.008
    px = 0.10  # the post stands clear of a mop head (half length 0.06) resting at pos
    top = max(clips) + 0.015
    _box(b, f"{name}_foot", (px, 0, 0.01), (0.03, 0.10, 0.01), rgba)
    _box(b, f"{name}_post", (px, 0, top / 2), (0.012, 0.012, top / 2), rgba)
    for k, z in enumerate(clips):
        _box(b, f"{name}_back{k}", (gap + t, 0, z), (t, gap + 2 * t, 0.015), rgba)
        _box(b, f"{name}_link{k}", ((gap + 2 * t + px) / 2, 0, z), ((px - gap - 2 * t) / 2, t, 0.015), rgba)
        for s in (-1, 1):
            _box(b, f"{name}_arm{k}{'ab'[s > 0]}", (0.0, s * (gap + t), z), (gap, t, 0.015), rgba)
    return Furniture(name, name)
