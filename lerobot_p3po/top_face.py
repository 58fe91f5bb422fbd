"""The top face of an object resting on a surface, measured from metric depth (issue 13).

Template matching places an object by translation and scale, so on a turned object, or on one of
other proportions, the annotated corners land where the reference's were: under an oblique camera a
turn about the vertical is a few pixels of height between two corners, and the points' direction was
off by more than 15 degrees on a third of the xArm lift's first frames. Depth measures the turn
instead: the support plane around the object (RANSAC), the flat region at the object's top height,
and the smallest rectangle around that region in the plane (its turn to a fraction of a degree on
the sim's first frames). A flat top of another outline (a disc, a hexagon) is measured as well, its
centre and height; only its sides do not say how it is turned.

An annotated point on a top face is kept as its place in that rectangle (each axis scaled to
[-1, 1]: a corner is (+-1, +-1) on any rectangle); on a new frame the object's rectangle is measured
again and the point put at the same place in it. Of the rectangle's four quarter turns, the one that
puts the points nearest the correspondence's guess names the corners (or the world's axes, below),
so a cube's corners stay its corners whichever way it is turned, and a box's corners go to a cube's.

A rectangle that something above it cuts a little (the gripper in front of a cube at reset: the
face's hull fills 0.79-0.81 of its rectangle there, a disc's 0.78-0.87) is told from a disc by what
borders it: depth above the top on a fifth of its rim (none on an uncovered top). Its sides still say
how it is turned (to the sim's yaw within half a degree on the axes lift's seeds 2013 and 2024), so
its points are placed as on a rectangle: those on the cut side off by the covered strip (1-1.5 px
there, against 3-5 px with the correspondence's layout).

Which corner of a square is which is a convention (it looks the same turned by 90 degrees), and so is
which end of a box. Named from the annotated object, a cube turned 20-45 degrees from it is nearly as
near another naming, and the correspondence's guess, a few pixels off, took another quarter turn on
3-6 of 66 cubes' first frames (the axes lift under a box's annotation, seeds 5000-5119, RESULTS
fortieth session), while the demonstrator grasps a cube the short way from the hand's rest pose: by
the world's axes. Where the camera's extrinsics are known the rectangle's frame is named after the
world's axes instead (the robot's base: TopFace.world_turn), on the annotated frame and on each
episode's first frame, so a cube's corners are named as its grasp turns whichever way the annotated
object lay; later frames keep the turn nearest the tracker's points.

A capsule lying on its side has no flat top, but the band of its top within FLAT_M is a stadium: an
elongated face with rounded ends (its pixels stay away from its rectangle's corners, a rectangle's
reach them). Its long side says how it is turned, and a rectangle's corners go where its straight
sides end (`TopFace.sides`), where the capsule's corner landmarks are: a box annotation's corners land
0.4-1.8 px from them on the sim's reset frames, 2-8 px with the box's template. A cube's or box's
template guesses a capsule's top centre a few pixels off (0.6-9 px on the axes lift's evaluation seeds,
its corners up to 20 px), on the table behind it or on its rounded side: on an episode's first frame a
face whose sides name its turn is then looked for on three rings around the guess, and the face found
must hold the guess's centre (the most interior point), not all its points.

On a flat top that is no rectangle (a disc, a hexagon) the annotated places are mapped onto it
radially: each point keeps its direction from the centre, turned as the correspondence's guess lies,
and its share of the way out (a rectangle's corner, on its edge, lands on the top's edge, where every
shape's corner landmarks are), about the measured centre. A new shape's points then stand on its top
as a box's do (the policy trains on boxes' measured points). Moving the guess's own layout onto the
measured centre instead, as before the forty-third session, kept the cube template's corners where
they fell on a disc, and the similarity fitted to them put the centre 1.5-2 px off on every cylinder.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from lerobot_p3po import geometry

WINDOW = 0.15  # the support plane is fitted in a square of this half size (share of the image diagonal)
PLANE_TOLERANCE_M = 0.004  # a pixel lies on the support plane within this
MIN_HEIGHT_M = 0.01  # a top face stands at least this far above its support
FLAT_M = 0.006  # a top face's pixels lie within this of the height at its seed pixel
MIN_PIXELS = 8
EDGE = 1.3  # an annotated point lies on the face when its place is within this in both axes
RECTANGLE = 0.885  # a face is a rectangle when its hull fills this share of its rectangle: boxes and cubes
# 0.94-0.99 on the sim's raw depth (0.90 on a thin face in float16 depth), discs 0.78-0.87, hexagons 0.76-0.84
SQUARE = 0.87  # a face is elongated when its short side is less than this share of its long side
SAME = 0.1  # on later frames a face is the episode's first one when each side is within this share of that one's
# ... or it replaces that one when it is a rectangle whose hull is this much larger: the first frame saw
# the face partly covered (the gripper in front of the cube at reset: a hull of 0.66 of the rectangle
# it would have, taken for a disc, then its whole square refused as another kind of face)
UNCOVERED = 1.25
CUT = 0.1  # a face is cut by something above it when this share of its rim stands above its top
# (xArm first frames: 0.20-0.27 where the gripper covers a cube, 0.00 on every uncovered top) ...
CUT_FILL = 0.75  # ... and its hull still fills this share of its rectangle: what is left of a square
# is then a rectangle with a corner or strip off (0.79-0.81, xArm seeds 2013 and 2024 of the axes lift); a
# cube covered half (seed 1010 of the plain lift: 0.66) leaves a shape whose rectangle is 8 x 5 cm on a 7 cm cube
ROUNDED = 0.26  # a face is rounded when its pixels stay this far (a share of its short half side, on average)
# from its rectangle's corners: the sim's boxes and cubes 0.03-0.21, discs 0.34-0.44, hexagons 0.41-0.50,
# a lying capsule's top 0.30-0.76 (reset frames, seeds 97000-97039)
STADIUM_ASPECT = 0.7  # ... and a stadium when it is rounded and this elongated (capsules 0.31-0.55; hexagons,
STADIUM_FILL = 0.7  # discs 0.81 and more) and its hull fills this share of its rectangle (capsules 0.73-0.90)
SEEDS_PX = (3, 6, 9)  # on an episode's first frame, a face missed at the guess is looked for on rings of these radii
ANGLES = np.deg2rad(np.arange(0.0, 90.0, 0.5))  # the rectangle's turns searched


@dataclass
class TopFace:
    centre: np.ndarray  # (3,) camera frame, on the face's plane
    axes: np.ndarray  # (2, 3) unit vectors along the rectangle's sides, the long side first
    half: np.ndarray  # (2,) half side lengths, metres, the long side's first
    normal: np.ndarray  # (3,) the support's normal, toward the camera
    support: float  # the support plane: the points p with p . normal == support
    fill: float = 1.0  # the share of the rectangle the face's convex hull fills
    above: float = 0.0  # the share of the face's rim (the pixels around it) that stands above its top
    rounded: float = 0.0  # how far the face's pixels stay from its rectangle's corners (share of the short half side)

    @property
    def cut(self) -> bool:
        """Whether the face is a rectangle partly covered by something above it (see the module's
        docstring): its sides give its turn, not its centre."""
        return not self.rectangle and self.above >= CUT and self.fill >= CUT_FILL

    @property
    def rectangle(self) -> bool:
        """Whether the face is a rectangle (a box's, a cube's), whose sides say how it is turned."""
        return self.fill >= RECTANGLE and not self.stadium  # a long capsule's band fills 0.90

    @property
    def stadium(self) -> bool:
        """Whether the face is an elongated top with rounded ends (a capsule lying down): its long side
        says how it is turned, and its corners are where its straight sides end (`sides`)."""
        return (self.rounded >= ROUNDED and self.aspect < STADIUM_ASPECT and self.fill >= STADIUM_FILL
                and self.above < CUT)

    @property
    def sides(self) -> np.ndarray:
        """(2,) half sides of the rectangle the points' places are scaled to: the face's rectangle, or on a
        stadium the one its straight sides span (each end's round part, as wide as the face, left out)."""
        return np.array([self.half[0] - self.half[1], self.half[1]]) if self.stadium else self.half

    @property
    def hull_area(self) -> float:
        """The area of the face's convex hull (m^2)."""
        return float(self.fill * 4.0 * self.half[0] * self.half[1])

    def uncovers(self, earlier: TopFace) -> bool:
        """Whether this face is `earlier` seen whole: a rectangle with a hull UNCOVERED times larger."""
        return self.rectangle and self.hull_area > UNCOVERED * earlier.hull_area

    @property
    def aspect(self) -> float:
        """Short side / long side (1: a square)."""
        return float(self.half[1] / self.half[0])

    def ray_hit(self, px: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(N, 3) points where the pixels' rays meet the face's plane."""
        rays = geometry.unproject(np.asarray(px, np.float64).reshape(-1, 2), np.ones(len(px)), k)
        depth = (self.centre @ self.normal) / (rays @ self.normal)
        return rays * depth[:, None]

    def coords(self, px: np.ndarray, k: np.ndarray, turn: int = 0) -> np.ndarray:
        """(N, 2) places of the pixels' points in the rectangle turned by `turn` quarter turns, each axis
        scaled to [-1, 1] (the inverse of `points`)."""
        (x, hx), (y, hy) = self._turned(turn)
        d = self.ray_hit(px, k) - self.centre
        return np.stack([d @ x / hx, d @ y / hy], 1)

    def radial(self, coords: np.ndarray, px: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(N, 3) points on a face that is no rectangle, from their annotated places `coords` ([s, t,
        aspect]) and the guess's pixels `px`: each point in its annotated direction from the centre,
        turned as the similarity that best maps the annotated places onto the guess turns them, at its
        share of the way out (max |s|, |t|: 1 on the annotated rectangle's edge) of the face's reach
        from its centre (its long half side: a disc's radius, a hexagon's vertices' distance)."""
        p = self.ray_hit(px, k)
        w = coords[:, 0] + 1j * coords[:, 1] * coords[:, 2]  # the annotated places, in proportion
        u, v = ((p - self.centre) @ self.axes.T).T  # the guess's places in the face's plane, metres
        z = u + 1j * v
        wc, zc = w - w.mean(), z - z.mean()
        turn = np.vdot(wc, zc)  # the turn of the least-squares similarity z ~ a * w + b
        turn = turn / abs(turn) if abs(turn) > 1e-12 else 1.0
        out = np.abs(coords[:, :2]).max(1)  # each point's share of the way out to the edge
        q = turn * self.half[0] * out * w / np.maximum(np.abs(w), 1e-9)
        return self.centre + q.real[:, None] * self.axes[0] + q.imag[:, None] * self.axes[1]

    def _turned(self, turn: int):
        """((x axis, its half side), (y axis, its half side)) of the rectangle turned by `turn` quarter turns."""
        a, b = self.axes
        ha, hb = self.sides
        return (((a, ha), (b, hb)), ((b, hb), (-a, ha)), ((-a, ha), (-b, hb)), ((-b, hb), (a, ha)))[turn % 4]

    def points(self, coords: np.ndarray, turn: int = 0) -> np.ndarray:
        """(N, 3) camera-frame points at the places `coords`, the rectangle turned by `turn` quarter turns."""
        (x, hx), (y, hy) = self._turned(turn)
        c = np.asarray(coords, np.float64).reshape(-1, 2)
        return self.centre + c[:, :1] * hx * x + c[:, 1:] * hy * y

    def world_turn(self, world_from_camera: np.ndarray) -> int:
        """The quarter turn (of 0 and 2 on an elongated face) whose x axis is turned least from the world's
        x axis about the vertical: the rectangle's frame named after the world's (the robot's base)."""
        r = np.asarray(world_from_camera, np.float64).reshape(4, 4)[:3, :3]
        turns = (0, 2) if self.aspect < SQUARE else (0, 1, 2, 3)
        x = [r @ self._turned(t)[0][0] for t in turns]  # each turn's x axis in the world
        return turns[int(np.argmin([abs(np.arctan2(v[1], v[0])) for v in x]))]


def _support_plane(points: np.ndarray, rng: np.random.Generator, iters: int = 100):
    """(normal toward the camera, offset) of the plane most of `points` lie on (RANSAC on every
    fourth point, refined on all of them)."""
    a, b, c = (points[rng.integers(0, len(points), iters)] for _ in range(3))
    n = np.cross(b - a, c - a)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.maximum(length, 1e-12)
    count = (np.abs(points[::4] @ n.T - np.sum(a * n, axis=1)) < PLANE_TOLERANCE_M).sum(0) * (length[:, 0] > 1e-12)
    best = int(np.argmax(count))
    return _fit_plane(points[np.abs(points @ n[best] - a[best] @ n[best]) < PLANE_TOLERANCE_M])


def _fit_plane(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(normal toward the camera, offset) of the least-squares plane through `points`."""
    centre = points.mean(0)
    n = np.linalg.svd(points - centre, full_matrices=False)[2][2]
    if n @ centre > 0:  # the camera (the origin) on the positive side
        n = -n
    return n, float(n @ centre)


def _min_rectangle(q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, float]:
    """(turn, centre (2,), half sides (2,)) of the smallest-area rectangle around 2D points, and the
    share of it their convex hull fills."""
    cos, sin = np.cos(ANGLES), np.sin(ANGLES)
    u, v = q @ np.stack([cos, sin]), q @ np.stack([-sin, cos])  # (N, angles): the points in each turned frame
    lo, hi = np.stack([u.min(0), v.min(0)]), np.stack([u.max(0), v.max(0)])
    area = np.prod(hi - lo, axis=0)
    i = int(np.argmin(area))
    mid = (lo[:, i] + hi[:, i]) / 2
    r = np.array([[cos[i], sin[i]], [-sin[i], cos[i]]])
    try:
        hull = ConvexHull(q).volume  # a 2D hull's volume is its area
    except QhullError:  # all on a line
        hull = 0.0
    return float(ANGLES[i]), r.T @ mid, (hi[:, i] - lo[:, i]) / 2, hull / max(float(area[i]), 1e-12)


def _refit_plane(points: np.ndarray, normal: np.ndarray, offset: float):
    """The plane near (normal, offset) that the points within 3 tolerances of it lie on (least
    squares), or None when too few do (the view moved too far: fit afresh)."""
    near = points[np.abs(points @ normal - offset) < 3 * PLANE_TOLERANCE_M]
    return _fit_plane(near) if len(near) >= 0.25 * len(points) else None


def measure(depth: np.ndarray, k: np.ndarray, seed_px: np.ndarray, support: TopFace | None = None) -> TopFace | None:
    """The top face holding pixel `seed_px` of z-depth map `depth` (metres), or None where there is
    none: no flat region standing MIN_HEIGHT_M above a support plane, one that leaves the window
    (a table, a wall), or is too small to measure. Discs and hexagons are measured too (`rectangle`
    tells: their sides do not say how they are turned). `support`: a face measured on an earlier
    frame of the same view, whose support plane is refined instead of searched for afresh (ten times
    faster)."""
    from scipy import ndimage

    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    r = max(8, int(round(WINDOW * np.hypot(h, w))))
    u0, v0 = (int(round(x)) for x in np.asarray(seed_px).ravel()[:2])
    if not (0 <= u0 < w and 0 <= v0 < h):
        return None
    y0, y1, x0, x1 = max(0, v0 - r), min(h, v0 + r + 1), max(0, u0 - r), min(w, u0 + r + 1)
    win = d[y0:y1, x0:x1].astype(np.float64)
    ok = np.isfinite(win) & (win > 0.05)
    if ok.sum() < 50:
        return None
    vs, us = np.mgrid[y0:y1, x0:x1]
    pts = geometry.unproject(np.stack([us[ok], vs[ok]], 1), win[ok], k)
    plane = _refit_plane(pts, support.normal, support.support) if support is not None else None
    normal, offset = plane or _support_plane(pts, np.random.default_rng(0))
    height = np.full(win.shape, np.nan)
    height[ok] = pts @ normal - offset  # distance above the support, toward the camera
    around = (slice(max(0, v0 - y0 - 1), v0 - y0 + 2), slice(max(0, u0 - x0 - 1), u0 - x0 + 2))  # the seed's 3x3
    seed = height[around]
    if not np.isfinite(seed).any() or np.nanmedian(seed) < MIN_HEIGHT_M:
        return None
    top_h = float(np.nanmedian(seed))
    flat = np.abs(np.nan_to_num(height, nan=-1.0) - top_h) < FLAT_M
    labels, _ = ndimage.label(flat)
    label = np.bincount(labels[around].ravel()).argmax()
    face = (labels == label) & (label > 0)
    border = face[0].any() or face[-1].any() or face[:, 0].any() or face[:, -1].any()
    if face.sum() < MIN_PIXELS or border:
        return None
    fp = geometry.unproject(np.stack([us[face], vs[face]], 1), win[face], k)
    e1 = np.cross(normal, np.eye(3)[np.argmin(np.abs(normal))])  # a basis of the plane
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    turn, c2, half, fill = _min_rectangle(np.stack([fp @ e1, fp @ e2], 1))
    along = np.cos(turn) * e1 + np.sin(turn) * e2
    across = np.cross(normal, along)
    if half[1] > half[0]:  # the long side first
        along, across, half = across, -along, half[::-1]
    level = float(np.median(fp @ normal))
    rel = fp - c2[0] * e1 - c2[1] * e2  # the face's pixels from its rectangle's centre
    u, v = rel @ along, rel @ across
    gaps = [np.min(np.hypot(u - sx * half[0], v - sy * half[1])) for sx in (-1, 1) for sy in (-1, 1)]
    rounded = float(np.mean(gaps) / half[1])  # how far its corners are from the face
    rim = ndimage.binary_dilation(face) & ~face & np.isfinite(height)
    above = float((height[rim] > top_h + FLAT_M).mean()) if rim.any() else 0.0
    return TopFace(c2[0] * e1 + c2[1] * e2 + level * normal, np.stack([along, across]), half, normal, offset, fill,
                   above, rounded)


def face_groups(groups: list, faces: list | None) -> list[tuple[int, np.ndarray]]:
    """(group number, its point indices) of each group of 2+ points (imaging.group_points) that all have a
    place on a measured top face (`faces`: the annotation's top_face, one [s, t, aspect] or None a point)."""
    return [(g, idx) for g, idx in enumerate(groups if faces else [])
            if len(idx) > 1 and all(faces[i] is not None for i in idx)]


def face_coords(depth: np.ndarray, k: np.ndarray, points: np.ndarray, image_size, object_ids=None,
                world_from_camera: np.ndarray | None = None) -> list:
    """The annotation side: for each point, its place on its object's top face and the face's aspect,
    [s, t, aspect], or None. The points are grouped into objects as the tracker groups them
    (imaging.group_points); a group's face is measured from each of its points in turn until one
    holds every point of the group (within EDGE); groups whose points lie on no one rectangular face
    get None (the places are read in a rectangle's frame). With the camera's `world_from_camera` the
    frame is the one named after the world's axes (TopFace.world_turn), else the face's measured one."""
    from lerobot_p3po.imaging import group_points

    out: list = [None] * len(points)
    for idx in group_points(points, tuple(image_size), object_ids):
        if len(idx) < 2:  # one point: no turn to read
            continue
        for seed in idx:
            face = measure(depth, k, points[seed])
            if face is None or not face.rectangle:
                continue
            st = face.coords(points[idx], k, 0 if world_from_camera is None else face.world_turn(world_from_camera))
            if np.all(np.abs(st) <= EDGE):
                for i, c in zip(idx, st, strict=True):
                    out[i] = [round(float(c[0]), 4), round(float(c[1]), 4), round(face.aspect, 4)]
                break
    return out


def place_group(depth: np.ndarray, k: np.ndarray, coords: np.ndarray, guess: np.ndarray, max_shift: float,
                like: TopFace | None = None, world_from_camera: np.ndarray | None = None
                ) -> tuple[TopFace, np.ndarray] | None:
    """The episode side: the face of one group's points (`coords`: face_coords' [s, t, aspect]),
    measured at the guess of its most interior point, and the points' (N, 3) places on it (camera
    frame); None when there is no face there or the placed points lie further than `max_shift` pixels
    from the guess on average (another object, an occluder). On a rectangle the points go to their
    places in the quarter turn that puts them nearest `guess` (the correspondence's or the tracker's
    pixels); where both the annotated face and this one are elongated, only the turns that keep the
    long side long count (a box's quarter turn is another box); a rectangle cut by something above
    it (TopFace.cut) counts as one on the episode's first frame, and later where the first was cut
    too; a stadium (TopFace.stadium) as the rectangle its straight sides span. On the episode's first frame,
    where the guess finds no face near it or a cut one, the nearest whole rectangle or stadium on rings
    of SEEDS_PX around it counts; there "near" is the interior point's shift, not the mean's. On
    another flat top the annotated places are mapped onto it radially (TopFace.radial).
    `like`: this episode's face on an earlier frame; a face whose sides differ from its by more than
    SAME, or that is a rectangle (a stadium) where that one was none or the other way round, is not taken
    (a hand covering part of it), unless it uncovers that one (TopFace.uncovers: then it is the
    episode's face from this frame on).
    `world_from_camera`, for places read in the world-named frame (face_coords): on the episode's first
    frame the turn is the one named after the world's axes, not the guess's (see the module's docstring)."""
    st = coords[:, :2]
    centre = int(np.argmin(np.abs(st).max(1)))  # the group's most interior point
    seed = guess[centre]
    face = measure(depth, k, seed, like)
    if like is None:  # the episode's first frame: the face must hold the guess's centre, not all its points
        # (a box's template on a capsule guessed its corners up to 20 px off where its centre was 5-9 px
        # off: the mean of the three missed max_shift, RESULTS forty-first session)
        placed = _place(face, st, coords, guess, k, None, centre)
        if placed is not None and placed.centre_shift <= max_shift and not face.cut:
            return _named(placed, max_shift, world_from_camera)
        # No face at the guess, or one cut by something above it: a guess a few pixels off a small top
        # (a capsule's under a cube's template: its centre on the table behind it, or on the rounded
        # side, where the flat band at the seed's height is a strip of the side, "cut" by the top above
        # it) finds it around it. Only a whole rectangle or stadium counts there: a cube the gripper
        # covers stays cut, and a disc found at the guess is kept (not a distractor's cube beside it).
        ring = np.deg2rad(np.arange(0, 360, 45))
        seeds = [seed + r * np.array([np.cos(a), np.sin(a)]) for r in SEEDS_PX for a in ring]
        around = [p for p in (_place(measure(depth, k, q), st, coords, guess, k, None, centre) for q in seeds)
                  if p and (p.face.rectangle or p.face.stadium) and p.centre_shift <= max_shift]
        best = min(around, key=lambda p: p.shift) if around else placed  # all its points nearest the guess
        return _named(best, max_shift, world_from_camera)
    if face is None:
        return None
    if like is not None and not face.uncovers(like) and (
            face.rectangle != like.rectangle or face.stadium != like.stadium  # a hand cutting into a box's face
            or np.any(np.abs(face.half - like.half) > SAME * like.half)):
        return None
    return _named(_place(face, st, coords, guess, k, like, centre), max_shift, world_from_camera, like)


class _Placed(NamedTuple):
    """A group's points placed on a face (place_group): each option's (N, 3) points, the one nearest the
    guess (`best`, `shift` pixels from it on average, `centre_shift` its most interior point's) and, on a
    face whose sides name its turn, the quarter turns the options are in."""

    shift: float
    centre_shift: float
    face: TopFace
    options: list
    best: int
    turns: tuple | None


def _place(face: TopFace | None, st: np.ndarray, coords: np.ndarray, guess: np.ndarray, k: np.ndarray,
           like: TopFace | None, centre: int) -> _Placed | None:
    """The group's points on `face` for place_group (None without a face)."""
    if face is None:
        return None
    # A cut face is taken for a rectangle on the episode's first frame or where that one was cut too:
    # a disc the hand covers later stays a disc. A stadium's places are read in its straight sides.
    rectangle = face.rectangle or face.stadium or (face.cut and (like is None or like.cut))
    if rectangle:
        turns = (0, 2) if max(coords[0, 2], face.aspect) < SQUARE else (0, 1, 2, 3)
        options = [face.points(st, t) for t in turns]
    else:
        turns, options = None, [face.radial(coords, guess, k)]
    off = [np.linalg.norm(geometry.project(p, k) - guess, axis=1) for p in options]
    best = int(np.argmin([o.mean() for o in off]))
    return _Placed(float(off[best].mean()), float(off[best][centre]), face, options, best, turns)


def _named(placed: _Placed | None, max_shift: float, world_from_camera, like: TopFace | None = None):
    """place_group's answer from _place's: None where it lies further than max_shift from the guess (its
    centre on the first frame, where there is no `like`) or there is no face; on the first frame with the
    camera's extrinsics the turn named after the world's axes."""
    if placed is None:
        return None
    shift, centre_shift, face, options, best, turns = placed
    if (centre_shift if like is None else shift) > max_shift:  # not near the guess: another object, an occluder
        return None
    if turns is not None and like is None and world_from_camera is not None:  # the guess found it, the world
        # names it (a guess turned half a box the other way lies further from the named corners than
        # max_shift: 10 px on a box turned -89 degrees, its named corners 0.1 px from the landmarks)
        best = turns.index(face.world_turn(world_from_camera))
    return face, options[best]
