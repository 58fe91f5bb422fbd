"""Weight-free semantic correspondence for low-texture scenes (the `classical` backend).

Nothing about the objects is hard-coded: everything is learned from the annotated reference
frame (`Annotation.image` and its points).

  grouping    points that lie close together on the reference belong to one object;
  object      each group's object is the salient region around its points: pixels whose colour
              stands out from the local background (the ROI's border colour);
  appearance  a group's template has three channels: lightness (shading and shape), chroma
              magnitude (how strongly coloured: the object against a grey table, whatever its
              hue) and the likelihood of the reference object's hue (separates the object from
              differently coloured look-alikes; flat, hence silent, when the object's colour
              changed);
  search      zero-mean normalised cross-correlation of each channel over the whole image at a
              range of scales (a smaller/bigger object) and in-plane turns (any angle, coarse at
              half resolution, then refined), best score wins (ties to the smallest turn: a
              symmetric object), sub-pixel peak; when the colour changed, by colourfulness on
              one coloured region at a time, near where the object starts in the dataset
              (`Annotation.starts`) or else was on the annotation frame;
  points      keep their position relative to the object: p' = o' + s R (p - o).

The object models (lerobot_p3po.imaging) are shared with the `classical` tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_p3po.errors import P3POError
from lerobot_p3po.imaging import SALIENCY_LAB, ObjectModel, build_model, channels, group_points, pinned, to_lab


# A colour (ab) change of more than this a pixel is a boundary between two things (one value tried; xArm seed
# 93001: where a yellow cylinder touches a red and a blue cube 27-41 a pixel, inside each object < 7 at p99).
COLOUR_JUMP_LAB = 8.0
# A region is the object only where its colourfulness match, less the position prior's cost, reaches this.
# Else some region still wins (an object covered by the hand loses its hue and its region: xArm capsule in
# the fingers, re-detection took the wooden stand in the corner at 0.13); the right regions of the xArm
# yellow-cylinder scenes score 0.42-0.66 (RESULTS.md, thirty-sixth session).
REGION_MIN_KEY = 0.3
# The start prior's least sigma, a share of the image diagonal (4.5 px at 224): objects that always start
# at one spot still get a few pixels' room (the prior picks a region; the fine search places it).
START_SIGMA_MIN = 0.02


def _subpixel(r: np.ndarray, y: int, x: int) -> tuple[float, float]:
    def peak(a, b, c):
        den = a - 2 * b + c
        return 0.0 if abs(den) < 1e-9 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))

    dx = peak(r[y, x - 1], r[y, x], r[y, x + 1]) if 0 < x < r.shape[1] - 1 else 0.0
    dy = peak(r[y - 1, x], r[y, x], r[y + 1, x]) if 0 < y < r.shape[0] - 1 else 0.0
    return x + dx, y + dy


def rotation(angle: float) -> np.ndarray:
    """2x2 rotation by `angle` radians in image coordinates (x right, y down: clockwise on screen)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def warp(template: np.ndarray, valid: np.ndarray, pivot, scale: float, angle: float):
    """The template scaled by `scale` and turned by `angle` about `pivot` (template pixels), onto a
    canvas just big enough, the pivot on the canvas pixel `at`. Returns (channels, mask of valid
    pixels, at)."""
    th, tw = template.shape[:2]
    a = scale * rotation(angle)
    corners = np.array([[-0.5, -0.5], [tw - 0.5, -0.5], [-0.5, th - 0.5], [tw - 0.5, th - 0.5]]) - pivot
    lo, hi = (corners @ a.T).min(0), (corners @ a.T).max(0)
    at = np.ceil(-lo).astype(int)
    size = (int(at[0] + np.ceil(hi[0])) + 1, int(at[1] + np.ceil(hi[1])) + 1)
    m = np.hstack([a, (at - a @ np.asarray(pivot, float))[:, None]])
    t = cv2.warpAffine(template, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    v = cv2.warpAffine(valid.astype(np.uint8), m, size, flags=cv2.INTER_NEAREST) > 0
    ys, xs = np.nonzero(v)
    if len(xs):  # no invalid margin: a template at the image border must fit there
        t, v = t[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1], v[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
        at = at - [xs.min(), ys.min()]
    return (t[..., None] if t.ndim == 2 else t), v, at


def ncc_map(image_ch: np.ndarray, template: np.ndarray, mask: np.ndarray, weights) -> np.ndarray | None:
    """Weighted sum over channels of zero-mean NCC over the template's `mask`, at every placement
    of the template in the image. Plain correlations only (OpenCV's masked matching is ~100x
    slower): with t' = (t - mean) * mask, NCC = corr(I, t') / (|t'| sd_mask(I) sqrt(n)). Windows
    with less than half the template's contrast are discounted (NCC of a flat window is noise)."""
    m = mask.astype(np.float32)
    n = float(m.sum())
    if n < 4:
        return None
    total = None
    for c, wgt in enumerate(weights):
        if wgt == 0:
            continue
        t = template[..., c]
        tz = (t - float((t * m).sum()) / n) * m
        tn = float(np.sqrt((tz * tz).sum()))
        t_sd = tn / np.sqrt(n)
        if t_sd < 1e-3:
            continue
        img = np.ascontiguousarray(image_ch[..., c])
        num = cv2.matchTemplate(img, tz, cv2.TM_CCORR)
        mu = cv2.matchTemplate(img, m, cv2.TM_CCORR) / n
        mu2 = cv2.matchTemplate(img * img, m, cv2.TM_CCORR) / n
        sd = np.sqrt(np.maximum(mu2 - mu * mu, 0.0))
        r = num / (tn * np.sqrt(n) * np.maximum(sd, 1e-6)) * np.clip(sd / (0.5 * t_sd), 0.0, 1.0)
        total = wgt * r if total is None else total + wgt * r
    return total


def prior_cost(prior, x, y):
    """The score a placement of the pivot at (x, y) (numbers or arrays) gives up under `prior` =
    (x, y, sigma, weight): up to `weight`, by a Gaussian of `sigma` px; 0 without a prior."""
    if prior is None:
        return 0.0
    px, py, sigma, weight = prior
    return weight * (1.0 - np.exp(-0.5 * ((x - px) ** 2 + (y - py) ** 2) / sigma**2))


def match_model(
    model: ObjectModel,
    image_ch: np.ndarray,
    search: tuple[int, int, int, int] | None,
    scales,
    weights,
    use_mask: bool = False,
    angles=(0.0,),
    pivot=None,
    prefer_upright: float = 0.0,
    prior: tuple[float, float, float, float] | None = None,
) -> tuple[float, float, float, float, float]:
    """Best (x, y, scale, angle, score) placement of the model's template in `image_ch`: (x, y) is
    where its `pivot` (template pixels; default the template's centre) lands, within `search`
    (x0, y0, x1, y1) if given; `angles` are the in-plane turns tried. `use_mask`: match the
    object's silhouette only, else its whole box (silhouette and surroundings). `prefer_upright`
    (score per radian) breaks the ties of symmetric objects (a cube looks the same turned by 90
    degrees) towards the smallest turn. `prior` = (x, y, sigma, weight): placements of the pivot
    far from (x, y) lose up to `weight` of score, by a Gaussian of `sigma` px."""
    h, w = image_ch.shape[:2]
    th, tw = model.template.shape[:2]
    pivot = np.array([(tw - 1) / 2, (th - 1) / 2]) if pivot is None else np.asarray(pivot, float)
    valid = model.mask if use_mask else np.ones((th, tw), bool)
    best = (float(pivot[0] + model.box[0]), float(pivot[1] + model.box[1]), 1.0, 0.0, -np.inf)
    best_key = -np.inf
    for s in scales:
        for a in angles:
            t, v, at = warp(model.template, valid, pivot, s, a)
            nh, nw = v.shape
            # Window of top-left corners whose pivot falls in the search box.
            whole = (at[0], at[1], w - nw + at[0] + 1, h - nh + at[1] + 1)
            sx0, sy0, sx1, sy1 = search if search is not None else whole
            x0, y0 = max(int(sx0) - at[0], 0), max(int(sy0) - at[1], 0)
            x1, y1 = min(int(sx1) - at[0] + nw, w), min(int(sy1) - at[1] + nh, h)
            if x1 - x0 < nw + 2 or y1 - y0 < nh + 2:
                continue
            r = ncc_map(image_ch[y0:y1, x0:x1], t, v, weights)
            if r is None:
                continue
            ranked = r
            if prior is not None:
                gy, gx = np.mgrid[0 : r.shape[0], 0 : r.shape[1]]
                ranked = r - prior_cost(prior, gx + x0 + at[0], gy + y0 + at[1])
            yy, xx = np.unravel_index(int(np.argmax(ranked)), r.shape)
            key = float(ranked[yy, xx]) - prefer_upright * abs(a)
            if key > best_key:
                fx, fy = _subpixel(r, yy, xx)
                best_key = key
                best = (x0 + fx + at[0], y0 + fy + at[1], float(s), float(a), float(r[yy, xx]))
    return best


def colour_regions(coloured: np.ndarray, lab_ab: np.ndarray):
    """Connected regions of the `coloured` pixels, split where the colour (Lab ab) jumps by more than
    COLOUR_JUMP_LAB a pixel: things of different colours that touch in the image are told apart.
    Returns (count, labels, stats) as cv2.connectedComponentsWithStats (label 0: the rest)."""
    gy, gx = np.gradient(lab_ab, axis=(0, 1))
    jump = np.sqrt((gx * gx + gy * gy).sum(-1)) > COLOUR_JUMP_LAB
    n, comp, stats, _ = cv2.connectedComponentsWithStats((coloured & ~jump).astype(np.uint8), connectivity=4)
    return n, comp, stats


def match_each_region(model: ObjectModel, image_ch: np.ndarray, lab_ab: np.ndarray, scales, angles,
                      prefer_upright: float, prior, min_area: float) -> tuple[float, float, float, float, float] | None:
    """The colourfulness search one coloured region at a time: the image's coloured pixels (chroma
    above SALIENCY_LAB; a grey table's is ~0) split into connected regions, and the template matched
    with its centre on each region while every other region is greyed out. On the whole image the
    template also fits a row of coloured things that together have its outline (a long box's
    silhouette over two cubes and the cylinder between them); alone, each region is judged as
    one object. The region: best by score less the prior's cost; None when no region has `min_area`
    pixels and a score less cost of REGION_MIN_KEY (then the whole image decides, as before regions).
    The placement on it: its best score, without the prior."""
    chroma = image_ch[..., 1]
    coloured = chroma > SALIENCY_LAB
    n, comp, stats = colour_regions(coloured, lab_ab)
    alone = image_ch.copy()  # only its chroma channel is rewritten (and matched) per region

    def match_alone(i: int, with_prior):
        x0, y0, w, h, _ = stats[i]
        own = cv2.dilate((comp == i).astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2).astype(bool)
        alone[..., 1] = np.where(own | ~coloured, chroma, 0.0)
        return match_model(model, alone, (x0, y0, x0 + w, y0 + h), scales, (0.0, 1.0, 0.0), angles=angles,
                           prefer_upright=prefer_upright, prior=with_prior)

    best, best_i, best_key = None, None, -np.inf
    for i in range(1, n):
        if stats[i][4] < min_area:
            continue
        found = match_alone(i, prior)
        key = found[4] - prior_cost(prior, found[0], found[1])
        if np.isfinite(found[4]) and key > best_key and key >= REGION_MIN_KEY:
            best, best_i, best_key = found, i, key
    if best is None or prior is None:
        return best
    # The prior picks the region, not the placement on it: one tighter than the object pulls the
    # placement off the object's own peak, towards where objects start.
    return match_alone(best_i, None)


def hue_strength(model: ObjectModel, image_ch: np.ndarray, x: float, y: float, scale: float,
                 angle: float = 0.0) -> float:
    """Mean reference-hue likelihood over the model's silhouette placed with its centre at (x, y),
    as a share of the reference's own. NCC is blind to amplitude: a faintly tinted region of the
    right outline (a tan wooden stand where a terracotta disc was annotated) matches the hue
    channel's pattern as well as the object does, but holds a fraction of its hue."""
    th, tw = model.template.shape[:2]
    _, v, at = warp(model.template[..., 2:3], model.mask, [(tw - 1) / 2, (th - 1) / 2], scale, angle)
    h, w = image_ch.shape[:2]
    x0, y0 = int(round(x)) - at[0], int(round(y)) - at[1]
    cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x0 + v.shape[1], w), min(y0 + v.shape[0], h)
    inside = v[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
    ref = float(model.template[..., 2][model.mask].mean())
    if not inside.any() or ref <= 0:
        return 0.0
    return float(image_ch[cy0:cy1, cx0:cx1, 2][inside].mean()) / ref


def place_points(model: ObjectModel, x: float, y: float, scale: float, angle: float = 0.0, pivot=None) -> np.ndarray:
    """The model's points when its pivot (default the template's centre) lands at (x, y), scaled
    and turned."""
    th, tw = model.template.shape[:2]
    pivot = np.array([(tw - 1) / 2, (th - 1) / 2]) if pivot is None else np.asarray(pivot, float)
    return ((model.points_rel - pivot) @ (scale * rotation(angle)).T + [x, y]).astype(np.float32)


def refine_points(
    model: ObjectModel,
    image_ch: np.ndarray,
    predicted: np.ndarray,
    scale: float,
    angle: float,
    weights,
    radius: int | None = None,
    search: int = 4,
    scales=(0.9, 0.95, 1.0, 1.05, 1.1, 1.15),
    aperture: float = 0.2,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point refinement: a patch of the model's template around each point (turned as the
    object), searched within `search` px of the object-level prediction (the object's parts may
    scale differently, e.g. a gripper's tips lie nearer than its wrist). A patch pins a point down
    only across its edges (the aperture problem): the move is kept along the directions its
    structure tensor constrains (eigenvalue >= `aperture` of the largest), so a point inside a
    face, whose patch holds one edge, does not slide along it. Returns refined points and their NCC
    scores."""
    th, tw = model.template.shape[:2]
    if radius is None:
        ext = float(np.ptp(model.points_rel, axis=0).max()) if len(model.points_rel) > 1 else 0.0
        radius = int(np.clip(0.3 * max(ext, min(th, tw) * 0.5), 5, 9))
    out = predicted.astype(np.float32).copy()
    scores = np.full(len(predicted), -np.inf, np.float32)
    for i, (pu, pv) in enumerate(model.points_rel):
        cu, cv = int(round(pu)), int(round(pv))
        x0, y0 = max(cu - radius, 0), max(cv - radius, 0)
        x1, y1 = min(cu + radius + 1, tw), min(cv + radius + 1, th)
        if x1 - x0 < 5 or y1 - y0 < 5:
            continue
        sub = ObjectModel(
            model.index[i : i + 1], (0, 0, x1 - x0, y1 - y0), np.array([[pu - x0, pv - y0]], np.float32),
            model.mask[y0:y1, x0:x1], model.hue_ab, model.chroma, model.template[y0:y1, x0:x1],
        )
        px, py = predicted[i]
        box = (int(np.floor(px)) - search, int(np.floor(py)) - search,
               int(np.floor(px)) + search + 1, int(np.floor(py)) + search + 1)
        x, y, _, _, sc = match_model(sub, image_ch, box, [scale * f for f in scales], weights,
                                     angles=[angle], pivot=sub.points_rel[0])
        if np.isfinite(sc):
            turn = rotation(angle)
            out[i] = predicted[i] + turn @ pinned(sub.template, weights, aperture) @ turn.T @ [x - px, y - py]
            scores[i] = sc
    return out, scores


COARSE_HALF_MIN_PX = 24  # templates at least this big are searched coarsely at half resolution


@dataclass
class ClassicalCorrespondenceOptions:
    """Settings of the weight-free correspondence (tuned on renders of the xArm scene)."""

    min_scale: float = 0.7
    """Smallest object scale searched against the reference (a farther or smaller instance)."""
    max_scale: float = 1.4
    """Largest object scale searched (a nearer or bigger instance)."""
    num_scales: int = 15
    """Scales searched between the two, geometrically spaced (~5% apart)."""
    hue_min_score: float = 0.6
    """Coarse search by the reference hue is trusted above this NCC; below it the object's colour
    changed and the search falls back to colourfulness alone."""
    hue_min_strength: float = 0.55
    """... and only where the match holds this share of the reference's hue (its mean likelihood
    over the silhouette): NCC ignores amplitude, so a faintly tinted region of a like outline also
    scores high. On the xArm place scene a tan stand holds 0.44 of a terracotta target's hue; the
    target and the objects themselves hold 0.64 (a capsule where a box was annotated) to 1.06
    (RESULTS.md, fourteenth session). Below it the colourfulness search runs, which finds the
    object too when nothing else in the scene is coloured: a false alarm costs little."""
    prior_sigma: float = 0.05
    """When the colour changed, every coloured object matches colourfulness alike (a yellow cube
    among red and blue ones, where a teal one was annotated): the one nearer to where the object
    was on the reference frame is preferred, by a Gaussian of this share of the image diagonal
    (16 px at 224)..."""
    prior_weight: float = 0.5
    """... costing at most this score (colourfulness NCC is 0-1) far away; 0: no prior. Tuned on
    the xArm sim's seeds 93000-93005 (RESULTS.md, session 7: held-out seeds reported there)."""
    start_prior_weight: float = 1.0
    """With the annotation's `starts` (where its points start in the dataset's episodes, measured by
    `propagate`) the prior is centred where the object starts there, its sigma their spread (at least
    START_SIGMA_MIN of the diagonal), costing up to this score; 0: the annotation frame's prior above.
    xArm axes lift, yellow cylinder + 2 distractors, annotation on a box: the object found on 26 of 30
    first frames against 18 with the annotation frame's prior (seeds 93000-93029, tuned on: 0.5 gave
    23), 28 against 19 on held-out seeds 2000-2029, where the policy lifts it on 26 of 30 against 18
    (RESULTS.md, thirty-eighth session)."""
    each_region: bool = True
    """When the colour changed, the colourfulness search places the object on one coloured region
    at a time (`match_each_region`), not over the whole image, where a row of touching things of
    other colours (a box's outline over two cubes and the cylinder between them) also fits it.
    xArm axes lift, yellow cylinder + 2 distractors, annotation on a box: the object found (top
    centre within 10 px) on 17 of 30 first frames against 14 (seeds 93000-93029), 17 against 11
    (held-out 2000-2029); P3-PO lifts it on 18 of 30 episodes against 6 (the 60-demonstration
    policies: 16 against 6 on each of two training seeds; RESULTS.md, thirty-sixth session)."""
    refine_max_px: float = 4.0
    """A point's own patch may move it at most this far from the object-level placement (and is
    searched that far)."""
    refine_min_score: float = 0.8
    """... and only where its patch matches with at least this NCC per channel: a neighbour that
    touches the object in the image (a distractor just behind it) changes the patch's edges, and
    the best of a poor match is a move to nowhere. xArm place with 2 distractors, held-out seeds
    3000-3029: `object_top_center` p90 3.14 -> 1.13 px; the lift's 30 first frames unchanged
    (their patches match at >= 0.8; benchmarks/RESULTS.md, fourteenth session)."""
    aperture: float = 0.2
    """A point's own patch moves it only along the directions it pins down (structure-tensor
    eigenvalue >= this share of the largest; 0: any direction). On 30 first frames of turned cubes
    and boxes (benchmarks/RESULTS.md, thirteenth session) `object_top_center`, whose patch holds one
    edge of the top face, went from 1.72 to 0.96 px median; the same for 0.1 to 0.35."""
    max_angle_deg: float = 0.0
    """In-plane turns searched, +- this (180: any; 0: objects only translate and scale). Off by
    default: on the xArm sim's oblique camera a yawed object is not a turned image (its side faces
    change), and the search lost more than it gained (benchmarks/RESULTS.md, session 7)."""
    angle_step_deg: float = 15.0
    """Spacing of the coarse search's turns (refined to a quarter of it)."""
    prefer_upright: float = 0.01
    """Score given up per radian of turn: a symmetric object (a cube turned by 90 degrees looks
    unturned) is placed with the smallest turn that explains the image."""


class ClassicalCorrespondence:
    """Annotation -> the same points on a new scene's frame (see the module docstring)."""

    Options = ClassicalCorrespondenceOptions

    def __init__(self, annotation, options: ClassicalCorrespondenceOptions | None = None):
        o = self.options = options or ClassicalCorrespondenceOptions()
        if annotation.image is None:
            raise P3POError("the classical correspondence needs the annotation's reference image")
        ref = annotation.image
        self.image_size = ref.shape[:2]
        pts = annotation.points_array
        self.num_points = len(pts)
        lab = to_lab(ref)
        self.models = [
            build_model(lab, pts, idx)
            for idx in group_points(pts, self.image_size, getattr(annotation, "object_ids", None))
        ]
        self.scales = np.geomspace(o.min_scale, o.max_scale, o.num_scales)
        step = np.deg2rad(o.angle_step_deg) if o.max_angle_deg > 0 else 0.0
        n = int(np.floor(np.deg2rad(o.max_angle_deg) / step + 1e-6)) if step else 0
        self.angles = np.unique(np.clip(np.arange(-n, n + 1) * step, -np.pi, np.pi)) if n else np.zeros(1)
        if o.max_angle_deg >= 180.0:  # -180 and 180 are the same turn
            self.angles = self.angles[self.angles > -np.pi + 1e-6]
        self.step = step
        self.last_scores: list[float] = []
        # Per object, where its pivot (the template's centre) starts in the dataset and how far that
        # varies (Annotation.starts): its points' starts less their offsets from the pivot (scale 1).
        starts = getattr(annotation, "starts", None)
        self.starts = [None] * len(self.models)
        if starts and o.start_prior_weight > 0:
            st = np.asarray(starts, np.float64)
            for i, m in enumerate(self.models):
                th, tw = m.template.shape[:2]
                at = st[m.index, :2] - (m.points_rel - [(tw - 1) / 2, (th - 1) / 2])
                self.starts[i] = (*at.mean(0), float(st[m.index, 2].mean()))

    def __call__(self, image: np.ndarray, at_start: bool = True) -> np.ndarray:
        """The annotation's points on `image`. `at_start`: the image is an episode's start, where
        `Annotation.starts` says the objects begin; False (the pipeline's re-detection later in an
        episode, when things have moved): the annotation frame's prior."""
        lab = to_lab(image)
        out = np.zeros((self.num_points, 2), np.float32)
        self.last_scores = []
        o = self.options
        up = o.prefer_upright
        for m, start in zip(self.models, self.starts if at_start else [None] * len(self.models), strict=True):
            th, tw = m.template.shape[:2]
            if m.flat:
                # Flat background or table: nothing to match. The points stay where they were
                # clicked (with a fixed camera, the background is where it was).
                out[m.index] = place_points(m, m.box[0] + (tw - 1) / 2, m.box[1] + (th - 1) / 2, 1.0)
                self.last_scores.append(-np.inf)
                continue
            ch = channels(lab, m.hue_ab, m.chroma)
            # Coarse: every scale and turn; with turns, at half resolution when the template is big
            # enough to keep its detail there (4x cheaper; the fine search restores full resolution).
            k = 2 if len(self.angles) > 1 and min(th, tw) >= COARSE_HALF_MIN_PX else 1
            small = ch if k == 1 else cv2.resize(ch, (ch.shape[1] // k, ch.shape[0] // k), interpolation=cv2.INTER_AREA)
            if small.ndim == 2:
                small = small[..., None]
            coarse = [v / k for v in self.scales]
            if m.hue_ab is not None:
                # Coarse by the reference hue when the scene has it, else by colourfulness alone.
                x, y, s, a, sc = match_model(m, small, None, coarse, (0.0, 0.0, 1.0), angles=self.angles,
                                             prefer_upright=up)
                if sc < o.hue_min_score or hue_strength(m, small, x, y, s, a) < o.hue_min_strength:
                    diag = float(np.hypot(*small.shape[:2]))
                    # The prior (full-resolution pixels, then the coarse search's): where the object
                    # starts in the dataset, else where it was on the annotation frame.
                    if start is not None:
                        px, py, sigma, weight = (*start[:2], max(start[2], START_SIGMA_MIN * k * diag),
                                                 o.start_prior_weight)
                    else:
                        px, py, sigma, weight = (m.box[0] + (tw - 1) / 2, m.box[1] + (th - 1) / 2,
                                                 o.prior_sigma * k * diag, o.prior_weight)
                    prior = ((px - (k - 1) / 2) / k, (py - (k - 1) / 2) / k, sigma / k, weight) if weight > 0 else None
                    found = None
                    if o.each_region:
                        small_ab = lab[..., 1:] if k == 1 else cv2.resize(
                            lab[..., 1:], (small.shape[1], small.shape[0]), interpolation=cv2.INTER_AREA)
                        # A region under a tenth of the smallest silhouette searched is a speck, not an object.
                        min_area = 0.1 * float(m.mask.sum()) * (o.min_scale / k) ** 2
                        found = match_each_region(m, small, small_ab, coarse, self.angles, up, prior, min_area)
                    if found is None:  # no region stands out as the object: the whole image, as one
                        found = match_model(m, small, None, coarse, (0.0, 1.0, 0.0), angles=self.angles,
                                            prefer_upright=up, prior=prior)
                    x, y, s, a, sc = found
                weights = (1.0, 1.0, 1.0)  # lightness, chroma, hue
            else:
                weights = (1.0, 0.0)
                x, y, s, a, sc = match_model(m, small, None, coarse, weights, angles=self.angles, prefer_upright=up)
            if np.isfinite(sc):  # back to full-resolution pixels (pixel centres: k x + (k - 1) / 2)
                x, y, s = k * x + (k - 1) / 2, k * y + (k - 1) / 2, k * s
            else:  # the template fits the image at no scale: start from the click
                x, y, s, a = m.box[0] + (tw - 1) / 2, m.box[1] + (th - 1) / 2, 1.0, 0.0
            fine = [s * f for f in np.geomspace(0.96, 1.04, 5)]
            turns = [a + f * self.step / 4 for f in (-2, -1, 0, 1, 2)] if self.step else [a]
            box = (int(x) - 4, int(y) - 4, int(x) + 5, int(y) + 5)
            x2, y2, s2, a2, score = match_model(m, ch, box, fine, weights, use_mask=True, angles=turns,
                                                prefer_upright=up)
            if np.isfinite(score):
                x, y, s, a = x2, y2, s2, a2
            pred = place_points(m, x, y, s, a)
            ref, rs = refine_points(m, ch, pred, s, a, weights, search=int(np.ceil(o.refine_max_px)),
                                    aperture=o.aperture)
            used = sum(1 for c in weights if c)  # the score is a sum over the channels used
            ok = (np.isfinite(rs) & (rs >= o.refine_min_score * used)
                  & (np.linalg.norm(ref - pred, axis=1) <= o.refine_max_px))
            pred[ok] = ref[ok]
            self.last_scores.append(score)
            out[m.index] = pred
        h, w = image.shape[:2]
        out[:, 0] = np.clip(out[:, 0], 0, w - 1)
        out[:, 1] = np.clip(out[:, 1], 0, h - 1)
        return out
