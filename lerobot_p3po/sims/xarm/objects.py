"""The object shapes of the xArm sim (`--env.object=`): their MuJoCo geometry, how the gripper
holds them and their landmarks.

Every shape is one geom in the scene's `object` body, with the cube's physics (density, friction,
contact softness) so only the geometry changes. Each shape has its own frame: z up, x its long
axis, y the GRASP AXIS (the fingers close along it; at wrist yaw 0 they close along world y).

Landmarks, the same five names on every shape so that one annotation applies to all of them:
  object_top_center        the centre of the top (the highest point above the centre)
  object_top_corner_SS     a point on the top's edge in the (+-x, +-y) quadrant (pp, pm, mm, mp):
                           the corner of a cube or box, the hexagon's vertex of a prism, the rim
                           at 45 degrees of a cylinder, on a lying capsule where its straight part
                           ends, 45 degrees down its side from the top
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_p3po.errors import P3POError

SHAPES = ("cube", "box", "cylinder", "prism", "capsule")
CORNER_SIGNS = {"pp": (1, 1), "pm": (1, -1), "mm": (-1, -1), "mp": (-1, 1)}
# What the gripper can hold: half the width across its fingers, and the object's half height.
GRASP_HALF_WIDTH_M = (0.015, 0.045)
HALF_HEIGHT_M = (0.015, 0.06)
MAX_HALF_LENGTH_M = 0.08  # along x: the object stays within the camera's view of the table


class SceneError(P3POError):
    """A scene option (shape, size, colour, placement) that cannot be built; the message says what
    to change."""




@dataclass(frozen=True)
class ObjectShape:
    name: str
    geom: str  # MuJoCo geom type: box | cylinder | capsule | mesh
    size: tuple[float, ...]  # MuJoCo's geom size for that type
    half_height: float  # centre to bottom: the shape rests at table top + half_height
    grasp_half_width: float  # half the extent along y, where the fingers touch
    half_length: float  # half the extent along x
    symmetry_deg: float  # turning by this about z gives the same shape (0: any turn does)
    top_points: np.ndarray  # (5, 3) in the shape's frame: top centre, then corners pp, pm, mm, mp
    vertices: np.ndarray | None = None  # (V, 3) for a mesh (its convex hull is the shape)
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # geom in the body frame

    @property
    def key(self) -> tuple:
        """Tells apart the scenes of one shape at several sizes (`--env.object_scales`)."""
        return self.name, self.half_height, self.grasp_half_width, self.half_length

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle the shape covers on the table, at any yaw."""
        return float(np.hypot(self.half_length, self.grasp_half_width))

    def validate(self) -> ObjectShape:
        lo, hi = GRASP_HALF_WIDTH_M
        if not lo <= self.grasp_half_width <= hi:
            raise SceneError(f"{self.name}: half width {self.grasp_half_width:.3f} m across the fingers is "
                             f"impossible for the gripper: set --env.cube_half_size (or the shape's size flags) to "
                             f"give {lo}-{hi} m")
        lo, hi = HALF_HEIGHT_M
        if not lo <= self.half_height <= hi:
            raise SceneError(f"{self.name}: half height {self.half_height:.3f} m is impossible: set "
                             f"--env.cube_half_size (or the shape's size flags) to give {lo}-{hi} m")
        if self.half_length > MAX_HALF_LENGTH_M:
            raise SceneError(f"{self.name}: half length {self.half_length:.3f} m is too long: set "
                             f"--env.cube_half_size (or the shape's size flags) to give at most {MAX_HALF_LENGTH_M} m")
        return self


def _corners(x: float, y: float, z: float) -> np.ndarray:
    return np.array([[0.0, 0.0, z]] + [[sx * x, sy * y, z] for sx, sy in CORNER_SIGNS.values()])


def make_shape(name: str, half_size: float = 0.035, box_half_sizes=None, cylinder_radius=None,
               cylinder_half_height=None) -> ObjectShape:
    """The shape `name`, scaled by `half_size` (the cube's half edge, `--env.cube_half_size`) unless
    its own size flags are given."""
    s = float(half_size)
    if s <= 0:
        raise SceneError(f"cube_half_size={s} must be positive")
    if name == "cube":
        shape = ObjectShape("cube", "box", (s, s, s), s, s, s, 90.0, _corners(s, s, s))
    elif name == "box":
        sizes = list(box_half_sizes) if box_half_sizes is not None else [1.5 * s, 0.7 * s, 0.8 * s]
        if len(sizes) != 3 or min(sizes) <= 0:
            raise SceneError(f"box_half_sizes={sizes} must be 3 positive numbers (m): [x, y, z], y across the fingers")
        hx, hy, hz = (float(v) for v in sizes)
        shape = ObjectShape("box", "box", (hx, hy, hz), hz, hy, hx, 180.0, _corners(hx, hy, hz))
    elif name == "cylinder":
        r = float(cylinder_radius) if cylinder_radius is not None else 0.8 * s
        h = float(cylinder_half_height) if cylinder_half_height is not None else s
        if r <= 0 or h <= 0:
            raise SceneError(f"cylinder radius {r} and half height {h} must be positive (m)")
        c = r / np.sqrt(2.0)
        shape = ObjectShape("cylinder", "cylinder", (r, h), h, r, r, 0.0, _corners(c, c, h))
    elif name == "prism":  # an upright hexagonal prism, flats facing +-y (the fingers close on them)
        flat, h = 0.9 * s, s
        r = flat / np.cos(np.pi / 6)  # circumradius
        ang = np.deg2rad(np.arange(0, 360, 60))
        ring = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=1)
        verts = np.concatenate([np.c_[ring, np.full(6, -h)], np.c_[ring, np.full(6, h)]])
        # Corners: the vertices at 60, 300, 240 and 120 degrees lie in the pp, pm, mm, mp quadrants.
        shape = ObjectShape("prism", "mesh", (), h, flat, r, 60.0, _corners(r / 2, flat, h), vertices=verts)
    elif name == "capsule":  # lying along x, like the box; the fingers close across its diameter
        r, half_len = 0.6 * s, 0.5 * s
        c = r / np.sqrt(2.0)
        top = np.array([[0.0, 0.0, r]] + [[sx * half_len, sy * c, c] for sx, sy in CORNER_SIGNS.values()])
        quat = (np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0)  # the capsule's z axis onto x
        shape = ObjectShape("capsule", "capsule", (r, half_len), r, r, half_len + r, 180.0, top, quat=quat)
    else:
        raise SceneError(f"unknown object {name!r}: use one of {', '.join(SHAPES)} (or a list, '[cube,box]')")
    return shape.validate()


def parse_scales(value) -> tuple[float, ...]:
    """`--env.object_scales='[0.8,1,1.2]'` -> the size factors each episode draws one from (None: 1)."""
    if value is None:
        return (1.0,)
    try:
        scales = [float(v) for v in (value.strip().strip("[]").split(",") if isinstance(value, str) else value)]
    except (TypeError, ValueError):
        scales = []
    if not scales or min(scales) <= 0:
        raise SceneError(f"object_scales={value!r}: give positive size factors, e.g. '[0.8,1,1.2]'")
    return tuple(dict.fromkeys(scales))


def make_shapes(names, scales, half_size: float = 0.035, box_half_sizes=None, cylinder_radius=None,
                cylinder_half_height=None) -> tuple[ObjectShape, ...]:
    """Every (shape, size factor) an episode may draw: each shape's sizes (its flags, or the defaults
    of `half_size`) times each factor, validated for the gripper."""
    def scaled(v, k):
        return None if v is None else (np.asarray(v, float) * k).tolist()

    shapes = []
    for name in names:
        for k in scales:
            try:
                shapes.append(make_shape(name, half_size * k, scaled(box_half_sizes, k), scaled(cylinder_radius, k),
                                         scaled(cylinder_half_height, k)))
            except SceneError as e:
                if k == 1.0:
                    raise
                raise SceneError(f"--env.object_scales={k:g}: {e}") from None
    return tuple(shapes)


def parse_objects(value) -> tuple[str, ...]:
    """`--env.object=cube` or `--env.object='[cube,box]'` (a string, or a list from Python) -> names."""
    if isinstance(value, str):
        names = [v.strip().strip("'\"") for v in value.strip().strip("[]").split(",")]
    else:
        names = [str(v).strip() for v in value]
    names = [n for n in names if n]
    if not names:
        raise SceneError(f"--env.object={value!r} names no shape: use one of {', '.join(SHAPES)}")
    for n in names:
        if n not in SHAPES:
            raise SceneError(f"unknown object {n!r}: use one of {', '.join(SHAPES)} (or a list, '[cube,box]')")
    return tuple(dict.fromkeys(names))


def yaw_quat(yaw: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a turn by `yaw` radians about z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def grasp_yaw(object_yaw: float, symmetry_deg: float) -> float:
    """The wrist yaw closest to 0 that puts the fingers across the object's grasp axis."""
    if symmetry_deg <= 0:
        return 0.0
    period = np.deg2rad(symmetry_deg)
    return float((object_yaw + period / 2) % period - period / 2)
