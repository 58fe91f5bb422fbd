"""Weight-free online point tracker for low-texture scenes (the `classical` backend).

Plain pyramidal LK is dragged off textureless objects when something passes over them (measured on
the sim's renders: 11 px median error, 27% within 5 px, while the gripper passes above the cube), so
this tracker follows OBJECTS, not pixels:

  init    the points are grouped into objects as by the correspondence (the annotation's grouping);
          each object's appearance is re-learned from the episode's first frame: its silhouette,
          lightness, chroma and hue there (a new cube colour or size is learned, not assumed);
  track   per frame, each object's template, sampled sparsely on its silhouette, is searched in a
          small window around its last placement plus part of its last motion (`motion_prior`),
          at its last scale, and with `angle_step_deg` its in-plane angle (the window bounds how
          far a point can jump in one frame beyond what its motion predicts). The score is NCC
          (edges, shading) plus the share of template samples still seen (a robust Welsch term: a
          sample covered by an occluder of any colour counts ~0 instead of dragging the match);
          the current scale wins unless another clearly beats it. An object of 2+ points seen with
          depth and the camera's pose (a hand) is lifted to 3D on its first frame and also turned
          about the world's vertical while it moves (`turn_step_deg`, shape3d.py): a wrist's yaw
          under an oblique camera is no turn of the image; a turn's score adds how well the turned
          shape fits the depth image (`turn_depth_weight`). Each point is then
          refined with a patch of its own surroundings, close to the object-level prediction
          (an object's parts may move a little on their own: closing fingers; a moving lifted
          hand's points only along the line from their middle, `refine_radial`);
  occlude a point whose patch no longer matches (something in front of it) is flagged not visible
          and moves with its object, so it never drifts onto the occluder; an object whose
          template no longer matches at all holds its last placement.
  carry   an object that has been moving with another (a cube in the hand), matches worse than it
          and lags its motion, moves with it: the better seen of two things that move as one leads.
  hold    an object with no contrast (points clicked on flat background or table), or whose box
          has left the image, holds its placement, its points flagged not visible; points are
          always reported inside the image (not visible where their object put them outside).
One frame per call, no look-ahead: the same code runs in the dataset processor and at deployment.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_p3po.errors import P3POError
from lerobot_p3po.imaging import build_model, channels, group_points, pinned, to_lab
from lerobot_p3po.tracking.shape3d import Shape3D


@dataclass
class _Sparse:
    """A template as sample coordinates (S, 2) relative to its origin, values (S, C), weights (S,)."""

    q: np.ndarray
    val: np.ndarray
    wgt: np.ndarray

    def prepared(self, ch_weights):
        """Zero-mean, weighted template per channel, and its norm (the fixed half of NCC)."""
        w = self.wgt / self.wgt.sum()
        mean = (self.val * w[:, None]).sum(0)
        tz = (self.val - mean) * w[:, None]
        tsd = np.sqrt(((self.val - mean) ** 2 * w[:, None]).sum(0))
        return w, tz, tsd


def _ncc(samples: np.ndarray, w: np.ndarray, tz: np.ndarray, tsd: np.ndarray, ch_weights) -> np.ndarray:
    """samples (P, S, C) -> (P,) weighted sum over channels of weighted zero-mean NCC; a channel
    with no contrast in the template is ignored, and windows flatter than half the template's
    contrast are discounted (NCC of a flat window is noise)."""
    mean = np.einsum("psc,s->pc", samples, w)
    var = np.maximum(np.einsum("psc,s->pc", samples * samples, w) - mean * mean, 0.0)
    sd = np.sqrt(var)
    num = np.einsum("psc,sc->pc", samples, tz)
    r = num / np.maximum(sd * tsd, 1e-6) * np.clip(sd / np.maximum(0.5 * tsd, 1e-6), 0.0, 1.0)
    cw = np.asarray(ch_weights, np.float32) * (tsd > 1e-3)
    return r @ cw


def _robust(samples: np.ndarray, val: np.ndarray, ch_weights, sigma: float) -> np.ndarray:
    """samples (P, S, C) -> (P,) mean Welsch similarity exp(-d^2 / 2 sigma^2) to the template's
    values: a sample covered by an occluder (any colour) counts ~0 instead of dragging the match,
    and the score is the share of the template that is still seen."""
    w = np.asarray(ch_weights, np.float32)
    d2 = ((samples - val[None]) ** 2 * w).sum(-1) / w.sum()
    return np.exp(-0.5 * d2 / sigma**2).mean(-1)


def _sample(ch: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of (H, W, C) at float maps x, y of shape (P, S) -> (P, S, C)."""
    out = cv2.remap(ch, x.astype(np.float32), y.astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(*x.shape, ch.shape[-1])


def _parabola(a: float, b: float, c: float) -> float:
    den = a - 2 * b + c
    return 0.0 if abs(den) < 1e-9 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


def rotation(angle: float) -> np.ndarray:
    """2x2 rotation by `angle` radians in image coordinates (x right, y down: clockwise on screen)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]], np.float32)


def _search(ch, origin, scale, tmpl: _Sparse, prep, ch_weights, radius: int, sigma: float | None = None,
            turn: np.ndarray | None = None, q: np.ndarray | None = None):
    """Best placement (origin + integer offset, refined to sub-pixel) of a sparse template around
    `origin` at `scale`, its sample offsets turned by the 2x2 `turn` (or given as `q`: a 3D shape's
    projection). Returns (origin', score)."""
    w, tz, tsd = prep
    d = np.arange(-radius, radius + 1, dtype=np.float32)
    dx, dy = np.meshgrid(d, d)
    dx, dy = dx.ravel(), dy.ravel()
    if q is None:
        q = tmpl.q if turn is None else tmpl.q @ turn.T
    x = origin[0] + dx[:, None] + scale * q[None, :, 0]
    y = origin[1] + dy[:, None] + scale * q[None, :, 1]
    smp = _sample(ch, x, y)
    r = _ncc(smp, w, tz, tsd, ch_weights)
    if sigma is not None:  # NCC (edges, shading) plus the share of the template still seen
        r = r / float(sum(1 for c in ch_weights if c)) + _robust(smp, tmpl.val, ch_weights, sigma)
    r = r.reshape(2 * radius + 1, 2 * radius + 1)
    iy, ix = np.unravel_index(int(np.argmax(r)), r.shape)
    fx = _parabola(r[iy, ix - 1], r[iy, ix], r[iy, ix + 1]) if 0 < ix < 2 * radius else 0.0
    fy = _parabola(r[iy - 1, ix], r[iy, ix], r[iy + 1, ix]) if 0 < iy < 2 * radius else 0.0
    on_border = ix in (0, 2 * radius) or iy in (0, 2 * radius)
    best = np.array([origin[0] + d[ix] + fx, origin[1] + d[iy] + fy], np.float32)
    return best, float(r[iy, ix]), on_border


class _Object:
    """Tracking state of one group of points."""

    def __init__(self, lab, pts, index, point_radius: int, max_samples: int, aperture: float, outline=None,
                 geometry=None):
        m = build_model(lab, pts, index, outline)
        self.index, self.hue_ab, self.chroma = m.index, m.hue_ab, m.chroma
        self.flat = m.flat  # flat background or table: no search can place it, it is held
        # lightness, chroma and (chromatic objects only) hue, equally weighted
        self.ch_weights = (1.0, 1.0, 1.0) if m.hue_ab is not None else (1.0, 0.0)
        x0, y0, x1, y1 = m.box
        self.size = (x1 - x0, y1 - y0)
        # Object template: the silhouette plus a 1 px rim (its edge is what pins it down).
        sil = cv2.dilate(m.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        vv, uu = np.nonzero(sil)
        step = max(1, int(np.ceil(np.sqrt(len(uu) / max_samples))))
        keep = ((uu % step) == 0) & ((vv % step) == 0)
        # Sample offsets from the template's centre, about which the object turns.
        self.centre = np.array([(x1 - x0 - 1) / 2, (y1 - y0 - 1) / 2], np.float32)
        q = np.stack([uu[keep], vv[keep]], 1).astype(np.float32) - self.centre
        self.tmpl = _Sparse(q, m.template[vv[keep], uu[keep]], np.ones(len(q), np.float32))
        self.prep = self.tmpl.prepared(self.ch_weights)
        # Point patches: every ROI pixel within point_radius of the point (context included).
        self.points_rel = m.points_rel
        self.patches = []
        vv, uu = np.mgrid[0 : y1 - y0, 0 : x1 - x0]
        self.pinned = []  # per point: the directions its patch pins down (imaging.pinned)
        for pu, pv in m.points_rel:
            sel = (np.abs(uu - pu) <= point_radius) & (np.abs(vv - pv) <= point_radius)
            qq = np.stack([uu[sel] - pu, vv[sel] - pv], 1).astype(np.float32)
            t = _Sparse(qq, m.template[vv[sel], uu[sel]], np.ones(len(qq), np.float32))
            self.patches.append((t, t.prepared(self.ch_weights)))
            cu, cv = int(round(pu)), int(round(pv))
            window = m.template[max(cv - point_radius, 0) : cv + point_radius + 1,
                                max(cu - point_radius, 0) : cu + point_radius + 1]
            self.pinned.append(pinned(window, self.ch_weights, aperture).astype(np.float32))
        # Placement: the template's centre lands at `centre_px`, scaled by `scale`, turned by `angle`.
        self.centre_px = np.array([x0, y0], np.float32) + self.centre
        self.scale, self.angle = 1.0, 0.0
        # ... and with a 3D shape (2+ points, a frame with depth and the world's vertical) its offsets are
        # the shape's turned by `yaw` and seen where it is (shape3d.py).
        self.yaw = 0.0
        self.shape = None if geometry is None or len(index) < 2 else Shape3D.lift(
            *geometry, m.mask, np.array([x0, y0], np.float64), self.centre_px.astype(np.float64), q,
            np.array(m.points_rel, np.float64) + np.array([x0, y0]))
        self.motion = np.zeros(2, np.float32)  # its last frame-to-frame motion (0 while held)
        self.init_score = None
        self.share = 1.0  # its last match's score, a share of its first

    def offsets(self, yaw: float, at: np.ndarray) -> np.ndarray | None:
        """The template's sample offsets turned by `yaw`, the object's origin at `at` (None: no shape)."""
        return None if self.shape is None else self.shape.offsets(self.shape.samples, yaw, at)

    def point(self, j: int) -> np.ndarray:
        if self.shape is not None:
            return self.centre_px + self.scale * self.shape.offsets(self.shape.points[j : j + 1], self.yaw,
                                                                    self.centre_px)[0]
        return self.centre_px + self.scale * rotation(self.angle) @ (self.points_rel[j] - self.centre)


@dataclass
class ClassicalTrackerOptions:
    """Settings of the weight-free tracker (tuned on renders of the xArm scene at 15 fps)."""

    search_px: int = 3
    """Object search window, +- px around the predicted placement (objects move ~1 px a frame here)."""
    motion_prior: float = 0.5
    """Share of the object's last frame-to-frame motion added to where the search starts (1: constant
    velocity; 0: around the last placement; none after a hold): fast, smooth motion stays within the
    window (MetaWorld's pads move up to 7-14 px a frame at 480 px and 80 fps), and half of it
    overshoots less where a hand stops at once (a pressed button): benchmarks/RESULTS.md, session 11."""
    scale_step: float = 0.015
    """Relative scale change tried per look (apparent size changes slowly as things approach)."""
    scale_every: int = 2
    """Frames between two looks at other scales."""
    scale_margin: float = 0.005
    """Another scale must beat the current one by this score (no scale drift under occlusion)."""
    angle_step_deg: float = 0.0
    """In-plane turn tried per frame either way (4 follows 3 degrees a frame: a top-down camera's
    turning object); 0: no turn search. Off by default: on the xArm sim's oblique camera, objects
    and the gripper turning about the vertical are not turned images, and the search measured no
    better (benchmarks/RESULTS.md, session 7)."""
    angle_margin: float = 0.06
    """Another angle must beat the current one by this score (no drift of the angle under occlusion)."""
    turn_step_deg: float = 3.0
    """Turn about the world's vertical tried per frame either way, in `turn_looks` steps, by an object of
    2+ points lifted to 3D (shape3d.py: the frames come with depth, intrinsics and extrinsics; not one
    the caller places itself, `placed`: the pipeline's objects on a measured top face) that moves by itself: it has not
    stood still while another moved (what a hand comes to does not turn by itself: a carried cube
    turned by its score's false peaks, the lift at twice the spawn range 0.995 -> 0.911 within 5 px) and
    it moved `turn_min_motion_px` over its last frame. A wrist turns ~3 degrees a frame, and the score
    of a turn has false peaks a step or two beside the true one. 0: no 3D shapes (the image template
    only). On the xArm axes' +-90 degree turns, worst of 5 annotations: within 5 px 0.820 -> 0.909, the
    hand's far fingertip 0.20 -> 0.55-0.67 (benchmarks/RESULTS.md, forty-fourth session). 3 degrees
    (was 6) with the depth fit below: the finer grid alone bought nothing (the appearance score's peak
    sat 3-12 degrees past the true turn)."""
    depth_scale: bool = True
    """A lifted object's scale is read off each frame's depth (its first frame's depth over its depth
    now, Shape3D.depth), not searched: a searched scale trades off against the turn (a hand coming
    down, searched at 0.62 where its depth said 0.89, turned the wrong way to fit). Where the depth
    readings disagree the scale is searched as before. Place task, 6 expert episodes:
    right fingertip within 5 px 0.72 -> 0.99; keypoint_shapes worst of 5 annotations: prism 0.941 ->
    0.961, capsule 0.800 -> 0.821, rotated +-90 0.909 -> 0.914 (RESULTS.md, forty-fifth session)."""
    turn_looks: int = 4
    """Turns tried either way per frame: 1..turn_looks steps of turn_step_deg (up to 12 degrees a frame)."""
    turn_margin: float = 0.0
    """Another turn must beat the current one by this score."""
    turn_depth_weight: float = 2.0
    """Weight of the depth image's fit in a turn's score: the share of the shape's samples whose depth
    readings agree, within `turn_depth_tol_m`, on where the turned shape lies (Shape3D.agreement). The
    appearance score is dominated by the palm and the near finger and peaked 3-12 degrees past the true
    wrist yaw (the far fingertip 4-5 px off, across the fingers' line); the depth fit peaks within a step
    of it while the hand is free. Worst of 5 annotations, rotated +-90: wrist yaw error median 7.1 -> 1.9
    degrees, within 5 px 0.917 -> 0.961, delta_avg 0.849 -> 0.893 (RESULTS.md, fifty-first session).
    0: the appearance score alone."""
    turn_depth_tol_m: float = 0.01
    """Depth readings within this of their median agree (Shape3D.agreement)."""
    turn_min_motion_px: float = 0.5
    """An object that moved less than this (px) over its last frame is not turned: a thing at rest does not
    turn, and its score's false peaks would turn it (a hand held still, the first frames' objects)."""
    refine_px: int = 3
    """Point refinement window, +- px around the object-level prediction."""
    point_radius: int = 6
    """Half size (px) of each point's own patch."""
    aperture: float = 0.2
    """A point's patch moves it only along the directions it pins down (as the correspondence's
    option of that name): a point inside a face does not slide along the face's one edge. On the
    xArm axes lift's 30 demonstrations `object_top_center` went from 1.90 to 1.15 px (median of the
    episodes' medians; benchmarks/RESULTS.md, thirteenth session)."""
    refine_score: float = 0.55
    """A point's patch NCC (per channel) above which the refined position is taken."""
    refine_radial: bool = True
    """A lifted object that moves by itself (it has not stood still while another moved: a hand) has its
    points refined only along the line from its points' middle (a gripper's fingers closing), not across
    it: its turned 3D shape already puts them, and the far fingertip's patch, a sliver beside the palm,
    matched best ~3 px across from its landmark and pulled the point there (cylinder, worst of 5
    annotations: left fingertip 2.70 -> 1.25 px median; delta_avg up on all five keypoint_shapes
    conditions). False: refined along every direction its patch pins down, as before (RESULTS.md,
    fiftieth session)."""
    visible_score: float = 0.15
    """A point's patch NCC (per channel) below which it is flagged not visible (something covers it)."""
    lost_score: float = 0.25
    """An object whose score falls below this share of its first score is lost: held, points hidden."""
    max_samples: int = 400
    """Template samples per object (sparse sampling of its silhouette keeps a frame under ~4 ms)."""
    robust_sigma: float | None = 5.0
    """Welsch scale (Lab units) of the robust term (share of the template still seen); None: NCC only."""
    carry_ratio: float = 0.35
    """An object whose recent motion differs from another's by less than this share of its own is
    carried by it (a cube in the hand): while it matches worse than its carrier (`carry_weak`) it
    moves by the carrier's last motion, where its own match would stall on what the hand leaves of
    it (the place task's carried cube passing a distractor, RESULTS.md sixteenth session). 0: off."""
    carry_min_px: float = 0.3
    """Recent motion (px a frame) below which an object is not carried (still things move together)."""
    carry_frames: int = 8
    """Frames over which motions are compared (single frames differ by tracking noise)."""
    carry_weak: float = 0.05
    """A carried object whose match (a share of its first score) is this much weaker than its
    carrier's moves with the carrier: the better seen of two things that move as one leads."""


class ClassicalTracker:
    Options = ClassicalTrackerOptions

    def __init__(self, annotation, options: ClassicalTrackerOptions | None = None):
        self.options = options or ClassicalTrackerOptions()
        if not 0.0 <= self.options.motion_prior <= 1.0:
            raise P3POError(f"tracker option motion_prior={self.options.motion_prior} must lie in [0, 1] "
                            "(the share of the last motion the search expects again)")
        if self.options.carry_ratio < 0 or self.options.carry_frames < 1:
            raise P3POError(f"tracker options carry_ratio={self.options.carry_ratio} must be >= 0 (0: off) and "
                            f"carry_frames={self.options.carry_frames} >= 1")
        self.groups = group_points(
            annotation.points_array, tuple(annotation.image_size), getattr(annotation, "object_ids", None)
        )
        self.num_points = annotation.num_points
        self._objects: list[_Object] = []
        self._geometry = None  # the latest frame's (depth, intrinsics, world's vertical): `geometry`
        # Groups the caller places itself on every frame, turn included (the pipeline's objects on a
        # measured top face, top_face.py): not lifted to a 3D shape here. Set before `init`.
        self.placed: set[int] = set()
        # Each object is learned afresh on each episode's first frame, with the annotation's model's
        # decision on a one-point outline (imaging.build_model): decided again per frame, a peg + wall
        # silhouette a little less grey than on the annotation kept the wall (assembly, RESULTS 28th).
        # Only one-point objects have that decision: the others are not modelled here. Built here, not
        # taken from the correspondence: the tracker pairs with any correspondence backend (DIFT, DINOv2).
        ref = None if annotation.image is None or all(len(i) > 1 for i in self.groups) else to_lab(annotation.image)
        self._outline = [None if ref is None or len(idx) > 1 else build_model(ref, annotation.points_array, idx).outline
                         for idx in self.groups]

    def geometry(self, depth: np.ndarray | None, intrinsics: np.ndarray | None, up: np.ndarray | None) -> None:
        """The next frame's z-depth (metres), intrinsics (3x3) and the world's vertical in its camera
        frame: the objects of 2+ points learned on that frame (init, relocate) are lifted to 3D and
        searched over turns (`turn_step_deg`). Any of them None: image templates only."""
        ok = self.options.turn_step_deg > 0 and depth is not None and intrinsics is not None and up is not None
        self._geometry = None if not ok else (np.asarray(depth, np.float32).squeeze(),
                                              np.asarray(intrinsics, np.float64).reshape(3, 3),
                                              np.asarray(up, np.float64).reshape(3))

    def init(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        pts = np.asarray(points, np.float32).reshape(-1, 2)
        if len(pts) != self.num_points:
            raise P3POError(f"tracker built for {self.num_points} points got {len(pts)}")
        h, w = image.shape[:2]
        pts = np.clip(pts, 0, np.float32([w - 1, h - 1]))  # an object's model is learned from pixels inside the image
        lab = to_lab(image)
        opt = self.options
        self._objects = [_Object(lab, pts, idx, opt.point_radius, opt.max_samples, opt.aperture, self._outline[g],
                                 None if g in self.placed else self._geometry) for g, idx in enumerate(self.groups)]
        self.points = pts.copy()
        self.visible = np.ones(self.num_points, bool)
        self.lost = np.zeros(len(self._objects), bool)
        # Who moves with whom (carry_ratio): the objects' last frame-to-frame motions.
        self._recent = deque(maxlen=max(1, opt.carry_frames))
        self._carrier: list[int | None] = [None] * len(self._objects)
        self._carry_left = [0] * len(self._objects)
        self._waited = np.zeros((len(self._objects),) * 2, bool)  # [g, j]: g stood still while j moved
        for o in self._objects:
            self.visible[o.index] = not o.flat
        self._frame = 0
        self.patch_score = np.zeros(self.num_points, np.float32)
        return self.visible.copy()

    @property
    def hold(self) -> np.ndarray:
        """Per group, how well it is held where it is placed: its last match as a share of its first
        (0 once lost). The pipeline's re-detection reads it."""
        return np.array([0.0 if self.lost[g] else o.share for g, o in enumerate(self._objects)], np.float32)

    def relocate(self, image: np.ndarray, points: np.ndarray, group: int) -> None:
        """Restarts group `group` (an index into `groups`) at `points` (its points, (k, 2)) in this
        frame: its appearance is learned afresh there (the pipeline's re-detection of a lost object)."""
        idx = self.groups[group]
        h, w = image.shape[:2]
        self.points[idx] = np.clip(np.asarray(points, np.float32).reshape(-1, 2), 0, np.float32([w - 1, h - 1]))
        opt = self.options
        o = _Object(to_lab(image), self.points, idx, opt.point_radius, opt.max_samples, opt.aperture,
                    self._outline[group], None if group in self.placed else self._geometry)
        self._objects[group] = o
        for m in self._recent:  # its motion starts afresh here
            m[group] = 0.0
        self._carrier[group], self._carry_left[group] = None, 0
        self.visible[idx] = not o.flat
        self.lost[group] = False

    def _channels(self, image, o: _Object, expected: np.ndarray):
        """Matching channels on a crop around the object's reachable placements from `expected`
        (its centre's predicted placement); None once the object's box has left the image (the crop
        would hold nothing of it, or be empty)."""
        h, w = image.shape[:2]
        opt = self.options
        m = 2 * opt.search_px + opt.refine_px + opt.point_radius + 3
        r = 0.5 * o.scale * float(np.hypot(*o.size))  # the box's reach at any angle
        cx, cy = expected
        if cx + r <= 0 or cy + r <= 0 or cx - r >= w or cy - r >= h:
            return None
        x0, y0 = max(int(cx - r) - m, 0), max(int(cy - r) - m, 0)
        x1, y1 = min(int(cx + r) + m + 1, w), min(int(cy + r) + m + 1, h)
        lab = to_lab(image[y0:y1, x0:x1])
        return channels(lab, o.hue_ab, o.chroma), np.array([x0, y0], np.float32)

    def _carriers(self) -> list[int | None]:
        """Per object, the object that carries it, or None: a group of 2+ points that moved while it
        stood still (a hand comes to a cube; a hand's two fingers move together from the start, and
        a one-point group's motion is also its finger's closing), and over the last
        `carry_frames` frames it moved (`carry_min_px` a frame) and its motion differs from the
        other's by less than `carry_ratio` of its own. Carried stays on for `carry_frames` after
        that fails: a track that stalls behind the hand no longer moves with it, and that is when it
        must follow the hand."""
        opt = self.options
        motion = np.sum(self._recent, axis=0) if self._recent else np.zeros((len(self._objects), 2), np.float32)
        moving = np.linalg.norm(motion, axis=1) >= opt.carry_min_px * opt.carry_frames
        if len(self._recent) == opt.carry_frames:  # a whole window: who stood still while whom moved
            self._waited |= ~moving[:, None] & moving[None, :]  # (the 3D turns read it too)
        if opt.carry_ratio == 0:
            return list(self._carrier)  # off: every entry stays None
        one_point = np.array([len(o.index) < 2 for o in self._objects])
        for g in range(len(self._objects)):
            apart = np.linalg.norm(motion - motion[g], axis=1)
            apart[g] = np.inf
            apart[~self._waited[g]] = np.inf  # only what came to it can carry it (not a hand's other finger)
            apart[[c is not None for c in self._carrier]] = np.inf  # nor what is carried itself (no chains)
            apart[one_point] = np.inf
            j = int(np.argmin(apart))
            own = float(np.linalg.norm(motion[g]))
            if moving[g] and apart[j] < opt.carry_ratio * own:
                self._carrier[g], self._carry_left[g] = j, opt.carry_frames
            elif self._carry_left[g] > 0:
                self._carry_left[g] -= 1
            else:
                self._carrier[g] = None
        return list(self._carrier)

    def _depth_fit(self, o: _Object, at: np.ndarray, scale: float, yaw: float) -> float:
        """turn_depth_weight times the share of `o`'s 3D shape, turned by `yaw` with its origin at image px
        `at`, that this frame's depth image agrees with (0 without depth or weight)."""
        w = self.options.turn_depth_weight
        if not w or self._geometry is None:
            return 0.0
        return w * o.shape.agreement(self._geometry[0], at, scale * o.offsets(yaw, at), yaw,
                                     self.options.turn_depth_tol_m)

    def track(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not self._objects:
            raise P3POError("ClassicalTracker.track called before init")
        opt = self.options
        sig = opt.robust_sigma
        self._frame += 1
        carrier = self._carriers()
        for g, o in enumerate(self._objects):
            start = o.centre_px.copy()
            expected = start + opt.motion_prior * o.motion  # where the search starts (motion_prior)
            crop = None if o.flat else self._channels(image, o, expected)
            self.lost[g] = crop is None and not o.flat
            if crop is None:  # nothing to search: hold the placement, flag the points
                self.visible[o.index] = False
                o.motion[:] = 0.0
                continue
            ch, off = crop
            origin = expected - off
            best = (origin, -np.inf, o.scale, o.angle, o.yaw)
            # The current scale and angle first: another must beat them clearly (no drift under
            # occlusion). Size changes slowly (a look every few frames); a wrist turns fast.
            looks = [(o.scale, o.angle, 0.0)]
            z = None
            if o.shape is not None and self._geometry is not None and opt.depth_scale:
                # A lifted object's size is its distance, read off the depth image, not searched: a
                # searched scale traded off against a wrong turn (the hand shrunk to 0.62 where its depth
                # said 0.89; RESULTS.md, forty-fifth session).
                z = o.shape.depth(self._geometry[0], o.centre_px, o.scale * o.offsets(o.yaw, o.centre_px), o.yaw)
            if z is not None:
                looks = [(o.shape.z / z, o.angle, 0.0)]
            elif self._frame % max(1, opt.scale_every) == 0:
                looks += [(o.scale * (1 + d * opt.scale_step), o.angle, opt.scale_margin) for d in (-1, 1)]
            step = np.deg2rad(opt.angle_step_deg) if o.shape is None else 0.0  # a 3D shape turns in 3D
            looks += [(o.scale, o.angle + d * step, opt.angle_margin) for d in ((-1, 1) if step else ())]
            q = o.offsets(o.yaw, expected)  # a 3D shape's samples, seen where the object is expected
            for s, a, margin in looks:
                turn = rotation(a) if a else None  # no turn: no matrix product per look
                org, sc, border = _search(ch, origin, s, o.tmpl, o.prep, o.ch_weights, opt.search_px, sig, turn, q)
                if border:  # moved further than the window: look once more around the new spot
                    org, sc, _ = _search(ch, org, s, o.tmpl, o.prep, o.ch_weights, opt.search_px, sig, turn, q)
                if sc > best[1] + margin:
                    best = (org, sc, s, a, o.yaw)
            moves_itself = not self._waited[g].any()  # it never stood still while another moved
            if o.shape is not None and moves_itself and float(np.linalg.norm(o.motion)) >= opt.turn_min_motion_px:
                # Turns are tried where the looks above placed the object, +-1 px: a turn that could also
                # move the template over the whole window took the hand onto a cube it had started over
                # (RESULTS.md, forty-fourth session).
                # Each turn's score adds the depth image's fit of the turned shape (turn_depth_weight).
                step = np.deg2rad(opt.turn_step_deg)
                total = best[1] + self._depth_fit(o, best[0] + off, best[2], best[4])
                for yaw in [o.yaw + d * n * step for d in (-1, 1) for n in range(1, opt.turn_looks + 1)]:
                    org, sc, _ = _search(ch, best[0], best[2], o.tmpl, o.prep, o.ch_weights, 1, sig, None,
                                         o.offsets(yaw, expected))
                    fit = sc + self._depth_fit(o, org + off, best[2], yaw)
                    if fit > total + opt.turn_margin:
                        best, total = (org, sc, best[2], best[3], yaw), fit
            org, sc, s, a, yaw = best
            if o.init_score is None:
                o.init_score = max(sc, 1e-3)
            if sc < opt.lost_score * o.init_score:
                # The object is gone (fully occluded or out of view): hold it, flag its points.
                self.visible[o.index] = False
                self.lost[g] = True
                o.motion[:] = 0.0
                continue
            o.share = sc / o.init_score
            lead = None if carrier[g] is None else self._objects[carrier[g]]
            if lead is not None and o.share < lead.share - opt.carry_weak:
                # Covered by its carrier (the hand), what is left of it to match also fits where it
                # was: where its match lags the carrier's last motion by half or more (0.5 px at
                # least: tracking noise), it moves with the carrier (as a covered point with its object).
                lag = float(np.linalg.norm(org + off - start - lead.motion))
                if lag > max(0.5, 0.5 * float(np.linalg.norm(lead.motion))):
                    org = o.centre_px + lead.motion - off
            o.motion = org + off - start
            o.centre_px, o.scale, o.angle, o.yaw = org + off, s, a, yaw
            # Point refinement by NCC (edges and corners pin a point down; scores sum over channels).
            norm = float(sum(1 for c in o.ch_weights if c))
            turn = rotation(a) if a else None
            placed = [o.point(j) for j in range(len(o.patches))]
            radial = o.shape is not None and opt.refine_radial and moves_itself  # a hand, not what it comes to
            middle = np.mean(placed, axis=0) if radial else None
            for j, (patch, prep) in enumerate(o.patches):
                pred = placed[j] - off
                p, psc, _ = _search(ch, pred, s, patch, prep, o.ch_weights, opt.refine_px, turn=turn)
                pin = o.pinned[j] if turn is None else turn @ o.pinned[j] @ turn.T
                if radial:  # along the line from the points' middle only (fingers closing), not across it
                    r = (placed[j] - middle) / max(float(np.linalg.norm(placed[j] - middle)), 1e-6)
                    pin = np.outer(r, r).astype(np.float32) @ pin
                q = pred + pin @ (p - pred) if psc >= opt.refine_score * norm else pred
                self.points[o.index[j]] = q + off
                self.patch_score[o.index[j]] = psc
                self.visible[o.index[j]] = psc >= opt.visible_score * norm
        self._recent.append(np.array([o.motion for o in self._objects], np.float32))
        # An object may move partly out of view: its points outside the image are not visible and
        # are reported on the image border (the tracking state keeps where they really are).
        h, w = image.shape[:2]
        inside = (self.points >= 0).all(1) & (self.points[:, 0] <= w - 1) & (self.points[:, 1] <= h - 1)
        self.visible &= inside
        return np.clip(self.points, 0, np.float32([w - 1, h - 1])), self.visible.copy()
