"""Weight-free object models learned from one frame, shared by the classical correspondence, the
classical tracker and lifting: CIE Lab colour, grouping of points into objects, an object's salient
silhouette (its pixels against the local background) and its matching channels.

  grouping    points that lie close together on the reference belong to one object;
  object      each group's object is the salient region around its points: pixels whose colour
              stands out from the local background (the ROI's border colour);
  appearance  three channels: lightness (shading and shape), chroma magnitude (how strongly
              coloured: the object against a grey table, whatever its hue) and the likelihood of
              the reference object's hue (flat, hence silent, when the object's colour changed).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Colour contrast (CIE Lab units) above which a pixel stands out from the local background.
SALIENCY_LAB = 12.0
# Colour distance (Lab) within which a pixel shares the colour of the pixels at the points.
SEED_LAB = 25.0
# With 3 or more points, a colour (its ab, any lightness) found near one point only, within this
# distance of nothing near the others, is a neighbour's: a corner's window reaches over the edge.
SEED_AB_CONSENSUS = 15.0
# An object whose mean chroma is below this is achromatic (grey, black, white): hue is noise.
CHROMATIC_MIN = 10.0
# A template whose matched channels all vary less than this (Lab units, about a camera's noise)
# has nothing to match: a point clicked on flat background or table.
FLAT_LAB = 1.0


def to_lab(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> float32 Lab (L in 0-100)."""
    return cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)


def group_points(points: np.ndarray, image_size: tuple[int, int], object_ids=None) -> list[np.ndarray]:
    """Splits the K points into objects: the annotation's object_ids when given, otherwise
    single-linkage clusters of points closer than 8% of the image diagonal."""
    k = len(points)
    if object_ids is not None and len(object_ids) == k:
        ids = np.asarray(object_ids)
        return [np.flatnonzero(ids == i) for i in dict.fromkeys(ids.tolist())]
    link = 0.08 * float(np.hypot(*image_size))
    label = np.arange(k)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    for _ in range(k):
        for i in range(k):
            for j in range(k):
                if d[i, j] < link and label[j] != label[i]:
                    a, b = sorted((label[i], label[j]))
                    label[label == b] = a
    return [np.flatnonzero(label == g) for g in dict.fromkeys(label.tolist())]


def object_roi(points: np.ndarray, shape: tuple[int, int], margin_frac: float = 0.6, min_margin: int = 8):
    """Integer box (x0, y0, x1, y1), exclusive end, around the points plus a margin."""
    h, w = shape
    lo, hi = points.min(0), points.max(0)
    m = max(min_margin, int(np.ceil(margin_frac * float((hi - lo).max()))))
    x0, y0 = int(np.floor(lo[0])) - m, int(np.floor(lo[1])) - m
    x1, y1 = int(np.ceil(hi[0])) + m + 1, int(np.ceil(hi[1])) + m + 1
    return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)


def _consensus(seeds: list[np.ndarray]) -> list[np.ndarray]:
    """Per point, the colours of its window that some other point's window also shows (by ab, so
    the faces of one object, lit differently, agree): a corner clicked where a differently coloured
    neighbour touches the object sees the neighbour too, the object's other points do not. Only
    with 3 or more points (with 2, no majority); unchanged where nothing would be left."""
    if len(seeds) < 3:
        return seeds
    kept = []
    for i, own in enumerate(seeds):
        others = np.concatenate([o for j, o in enumerate(seeds) if j != i])
        if len(own) and len(others):
            d = np.linalg.norm(own[:, None, 1:] - others[None, :: max(1, len(others) // 256), 1:], axis=-1).min(1)
            own = own[d < SEED_AB_CONSENSUS]
        kept.append(own)
    return kept if sum(len(k) for k in kept) else seeds


def _at_points(fg: np.ndarray, points_roi: np.ndarray) -> np.ndarray:
    """The connected regions of `fg` that touch (within 3 px) one of the points."""
    n, comp = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    for u, v in points_roi:
        ui, vi = int(round(u)), int(round(v))
        keep[np.unique(comp[max(vi - 3, 0) : vi + 4, max(ui - 3, 0) : ui + 4])] = True
    keep[0] = False
    return keep[comp]


def sides_on_border(box: tuple[int, int, int, int], shape: tuple[int, int]) -> tuple[bool, bool, bool, bool]:
    """Which sides (top, bottom, left, right) of an ROI box (x0, y0, x1, y1) are the image's border."""
    x0, y0, x1, y1 = box
    return y0 <= 0, y1 >= shape[0], x0 <= 0, x1 >= shape[1]


def salient_mask(lab_roi: np.ndarray, points_roi: np.ndarray, outline: bool = False,
                 image_sides: tuple[bool, bool, bool, bool] = (False, False, False, False)) -> np.ndarray:
    """The object in an ROI: pixels that stand out from the ROI's border colour AND share the
    colours found at the points (those the points agree on, see `_consensus`: a different-coloured
    neighbour touching the object in the image is left out), in connected regions that touch
    (within 3 px) one of the points. `outline` (one point: see `build_model`): a point clicked on its
    object's outline also sees what lies beyond it (a peg's top against the wall behind, a second
    background colour the border's median does not hold); when most of the colours at the point have
    regions the ROI contains and the rest, whose regions run into the ROI's border, lie along less
    than half of their outline, the rest are that background and are left out. Kept: a minority of
    contained colours (a highlight or a blend on an object bigger than the ROI) and a contained region
    the rest surrounds (a mark on a bigger object's face: the object is the face). `image_sides`: the
    ROI's sides (top, bottom, left, right) that are the image's border, beyond which the object may go
    on: a region reaching them says nothing."""
    border = np.concatenate([lab_roi[0], lab_roi[-1], lab_roi[:, 0], lab_roi[:, -1]])
    bg = np.median(border, axis=0)
    fg = np.linalg.norm(lab_roi - bg, axis=-1) > SALIENCY_LAB
    seeds = []
    for u, v in points_roi:
        ui, vi = int(round(u)), int(round(v))
        win = (slice(max(vi - 2, 0), vi + 3), slice(max(ui - 2, 0), ui + 3))
        seeds.append(lab_roi[win][fg[win]])
    seeds = _consensus(seeds)
    seeds = np.concatenate(seeds) if seeds else np.zeros((0, 3), np.float32)
    if len(seeds):
        seeds = seeds[:: max(1, len(seeds) // 64)]
        near = np.linalg.norm(lab_roi[:, :, None, :] - seeds[None, None], axis=-1) < SEED_LAB  # (h, w, seeds)
        if outline and len(points_roi) == 1:
            edge = np.zeros(fg.shape, bool)
            for side, cut in zip((0, -1), image_sides[:2], strict=True):
                edge[side] |= not cut
            for side, cut in zip((0, -1), image_sides[2:], strict=True):
                edge[:, side] |= not cut
            inner = [i for i in range(len(seeds)) if not (_at_points(fg & near[..., i], points_roi) & edge).any()]
            if len(seeds) / 2 <= len(inner) < len(seeds):
                held = _at_points(fg & near[..., inner].any(-1), points_roi)
                grown = cv2.dilate(held.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=2)
                ring = grown.astype(bool) & ~held  # its outline
                rest = fg & np.delete(near, inner, axis=-1).any(-1)
                if (ring & rest).sum() < 0.5 * ring.sum():
                    near = near[..., inner]
        fg &= near.any(-1)
    mask = _at_points(fg, points_roi)
    if mask.sum() < 4:  # nothing salient: the whole ROI is the template
        mask[:] = True
    return mask


def pinned(patch: np.ndarray, weights, aperture: float) -> np.ndarray:
    """2x2 projection onto the directions in which a patch (h, w, C) pins a point down (the aperture
    problem): the eigenvectors of its structure tensor (channels weighted as in matching) whose
    eigenvalue is >= `aperture` of the largest. A corner keeps both, an edge its normal, a flat patch
    none: a point refined by matching its patch moves only along these. aperture 0: the identity."""
    if aperture <= 0:
        return np.eye(2)
    gy, gx = np.gradient(np.asarray(patch, np.float64), axis=(0, 1))
    w = np.asarray(weights, np.float64)[: patch.shape[2]]
    j = np.array([[(gx * gx * w).sum(), (gx * gy * w).sum()], [(gx * gy * w).sum(), (gy * gy * w).sum()]])
    lam, vec = np.linalg.eigh(j)
    vec = vec[:, lam >= aperture * max(float(lam[-1]), 1e-12)]
    return vec @ vec.T


@dataclass
class ObjectModel:
    """One group's appearance, learned from a frame where its points are known."""

    index: np.ndarray  # which of the K points
    box: tuple[int, int, int, int]  # ROI in the source frame
    points_rel: np.ndarray  # (k, 2) points relative to the ROI's top-left
    mask: np.ndarray  # (h, w) bool object pixels
    hue_ab: np.ndarray | None  # mean (a, b) direction of a chromatic object, None if achromatic
    chroma: float
    template: np.ndarray  # (h, w, C) float32 channels
    outline: bool = False  # its silhouette left out the background beyond a one-point outline (build_model)

    @property
    def size(self) -> tuple[int, int]:
        x0, y0, x1, y1 = self.box
        return x1 - x0, y1 - y0

    @property
    def flat(self) -> bool:
        """No contrast in the channels the matchers weigh (lightness; chroma and hue too for a
        chromatic object): NCC is silent, so no search can place this object."""
        used = self.template if self.hue_ab is not None else self.template[..., :1]
        return bool((used.reshape(-1, used.shape[-1]).std(0) < FLAT_LAB).all())


def channels(lab: np.ndarray, hue_ab: np.ndarray | None, chroma_ref: float) -> np.ndarray:
    """(H, W, C) matching channels: lightness, chroma magnitude, and (chromatic objects only) the
    likelihood of the reference hue."""
    ab = lab[..., 1:]
    c = np.linalg.norm(ab, axis=-1)
    out = [lab[..., 0], c]
    if hue_ab is not None:
        cos = (ab @ hue_ab) / np.maximum(c, 1e-3)
        like = np.clip(cos, 0.0, 1.0) ** 4 * np.minimum(c / max(chroma_ref, 1e-3), 1.0)
        out.append(like * 100.0)
    return np.stack(out, axis=-1).astype(np.float32)


def _silhouette(lab: np.ndarray, pts: np.ndarray, outline: bool) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """An object's ROI box and salient mask, the ROI grown to the whole salient object (at most twice
    the points' box each way), so the template holds the object's silhouette, not only the
    neighbourhood of the points."""
    h, w = lab.shape[:2]

    def mask_in(box):
        x0, y0, x1, y1 = box
        return salient_mask(lab[y0:y1, x0:x1], pts - np.array([x0, y0], np.float32), outline,
                            sides_on_border(box, (h, w)))

    x0, y0, x1, y1 = object_roi(pts, (h, w))
    bx0, by0, bx1, by1 = x0, y0, x1, y1
    ext = max(x1 - x0, y1 - y0)
    mask = mask_in((x0, y0, x1, y1))
    for _ in range(4):
        ys, xs = np.nonzero(mask)
        if not len(xs) or mask.all():
            break
        nx0 = max(min(x0 + xs.min() - 3, bx0), bx0 - ext // 2, 0)
        ny0 = max(min(y0 + ys.min() - 3, by0), by0 - ext // 2, 0)
        nx1 = min(max(x0 + xs.max() + 4, bx1), bx1 + ext // 2, w)
        ny1 = min(max(y0 + ys.max() + 4, by1), by1 + ext // 2, h)
        if (nx0, ny0, nx1, ny1) == (x0, y0, x1, y1):
            break
        x0, y0, x1, y1 = int(nx0), int(ny0), int(nx1), int(ny1)
        mask = mask_in((x0, y0, x1, y1))
    return (x0, y0, x1, y1), mask


def _chroma(lab: np.ndarray, box, mask: np.ndarray) -> float:
    x0, y0, x1, y1 = box
    return float(np.linalg.norm(lab[y0:y1, x0:x1, 1:][mask], axis=-1).mean())


def build_model(lab: np.ndarray, points: np.ndarray, index: np.ndarray, outline: bool | None = None) -> ObjectModel:
    """`outline`: None decides (below); True/False as a model of the same object decided on another frame
    (the tracker re-learns each episode's first frame as the annotation's model did)."""
    pts = points[index]
    box, mask = _silhouette(lab, pts, outline=False)
    used = False
    if len(pts) == 1 and (outline or (outline is None and _chroma(lab, box, mask) < CHROMATIC_MIN)):
        # A grey silhouette of one point may be a coloured object and the background beyond its
        # outline (salient_mask's `outline`): kept if that silhouette is coloured.
        box2, mask2 = _silhouette(lab, pts, outline=True)
        if outline or _chroma(lab, box2, mask2) >= CHROMATIC_MIN:
            box, mask, used = box2, mask2, True
    x0, y0, x1, y1 = box
    roi = lab[y0:y1, x0:x1]
    rel = pts - np.array([x0, y0], np.float32)
    ab = roi[..., 1:][mask]
    mean_ab = ab.mean(0)
    chroma = _chroma(lab, box, mask)
    hue = mean_ab / np.linalg.norm(mean_ab) if chroma >= CHROMATIC_MIN and np.linalg.norm(mean_ab) > 1e-3 else None
    tmpl = channels(roi, hue, chroma)
    return ObjectModel(index, (x0, y0, x1, y1), rel, mask, hue, chroma, tmpl, used)
