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
              range of scales (a smaller/bigger object), best score wins, sub-pixel peak;
  points      keep their position relative to the object: p' = o' + s (p - o).

The same object models and matcher are used by the `classical` tracker (classical_tracker.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_p3po.errors import P3POError

# Colour contrast (CIE Lab units) above which a pixel stands out from the local background.
SALIENCY_LAB = 12.0
# Colour distance (Lab) within which a pixel shares the colour of the pixels at the points.
SEED_LAB = 25.0
# An object whose mean chroma is below this is achromatic (grey, black, white): hue is noise.
CHROMATIC_MIN = 10.0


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


def salient_mask(lab_roi: np.ndarray, points_roi: np.ndarray) -> np.ndarray:
    """The object in an ROI: pixels that stand out from the ROI's border colour AND share the
    colours found at the points (a different-coloured neighbour touching the object in the image
    is left out), in connected regions that touch (within 3 px) one of the points."""
    border = np.concatenate([lab_roi[0], lab_roi[-1], lab_roi[:, 0], lab_roi[:, -1]])
    bg = np.median(border, axis=0)
    fg = np.linalg.norm(lab_roi - bg, axis=-1) > SALIENCY_LAB
    seeds = []
    for u, v in points_roi:
        ui, vi = int(round(u)), int(round(v))
        win = (slice(max(vi - 2, 0), vi + 3), slice(max(ui - 2, 0), ui + 3))
        seeds.append(lab_roi[win][fg[win]])
    seeds = np.concatenate(seeds) if seeds else np.zeros((0, 3), np.float32)
    if len(seeds):
        seeds = seeds[:: max(1, len(seeds) // 64)]
        d = np.linalg.norm(lab_roi[:, :, None, :] - seeds[None, None], axis=-1).min(-1)
        fg &= d < SEED_LAB
    n, comp = cv2.connectedComponents(fg.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    for u, v in points_roi:
        ui, vi = int(round(u)), int(round(v))
        win = comp[max(vi - 3, 0) : vi + 4, max(ui - 3, 0) : ui + 4]
        keep[np.unique(win)] = True
    keep[0] = False
    mask = keep[comp]
    if mask.sum() < 4:  # nothing salient: the whole ROI is the template
        mask[:] = True
    return mask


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

    @property
    def size(self) -> tuple[int, int]:
        x0, y0, x1, y1 = self.box
        return x1 - x0, y1 - y0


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


def build_model(lab: np.ndarray, points: np.ndarray, index: np.ndarray) -> ObjectModel:
    pts = points[index]
    h, w = lab.shape[:2]
    x0, y0, x1, y1 = object_roi(pts, (h, w))
    mask = salient_mask(lab[y0:y1, x0:x1], pts - np.array([x0, y0], np.float32))
    # Grow the ROI to the whole salient object (at most twice the points' box each way), so the
    # template holds the object's silhouette, not only the neighbourhood of the points.
    bx0, by0, bx1, by1 = x0, y0, x1, y1
    ext = max(x1 - x0, y1 - y0)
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
        mask = salient_mask(lab[y0:y1, x0:x1], pts - np.array([x0, y0], np.float32))
    roi = lab[y0:y1, x0:x1]
    rel = pts - np.array([x0, y0], np.float32)
    ab = roi[..., 1:][mask]
    mean_ab = ab.mean(0)
    chroma = float(np.linalg.norm(ab, axis=-1).mean())
    hue = mean_ab / np.linalg.norm(mean_ab) if chroma >= CHROMATIC_MIN and np.linalg.norm(mean_ab) > 1e-3 else None
    tmpl = channels(roi, hue, chroma)
    return ObjectModel(index, (x0, y0, x1, y1), rel, mask, hue, chroma, tmpl)


def _subpixel(r: np.ndarray, y: int, x: int) -> tuple[float, float]:
    def peak(a, b, c):
        den = a - 2 * b + c
        return 0.0 if abs(den) < 1e-9 else float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))

    dx = peak(r[y, x - 1], r[y, x], r[y, x + 1]) if 0 < x < r.shape[1] - 1 else 0.0
    dy = peak(r[y - 1, x], r[y, x], r[y + 1, x]) if 0 < y < r.shape[0] - 1 else 0.0
    return x + dx, y + dy


def _masked_ncc(image_ch: np.ndarray, template: np.ndarray, mask: np.ndarray, weights) -> np.ndarray | None:
    """Weighted sum over channels of masked zero-mean NCC, every placement of the template in a
    (small) image; numpy over sliding windows, cheaper than OpenCV's masked path for search windows
    of a few pixels."""
    from numpy.lib.stride_tricks import sliding_window_view

    th, tw = template.shape[:2]
    m = mask.astype(np.float32)
    n = float(m.sum())
    if n < 4:
        return None
    total = None
    for c, wgt in enumerate(weights):
        if wgt == 0:
            continue
        t = template[..., c]
        tm = float((t * m).sum()) / n
        tz = (t - tm) * m
        tn = float(np.sqrt((tz * tz).sum()))
        t_sd = tn / np.sqrt(n)
        if t_sd < 1e-3:
            continue
        win = sliding_window_view(image_ch[..., c], (th, tw))  # (Hr, Wr, th, tw)
        num = np.einsum("ijkl,kl->ij", win, tz, optimize=True)
        s1 = np.einsum("ijkl,kl->ij", win, m, optimize=True)
        s2 = np.einsum("ijkl,kl->ij", win * win, m, optimize=True)
        var = np.maximum(s2 / n - (s1 / n) ** 2, 0.0)
        sd = np.sqrt(var)
        r = num / (tn * np.sqrt(n) * np.maximum(sd, 1e-6))
        r = r * np.clip(sd / (0.5 * t_sd), 0.0, 1.0)
        total = wgt * r if total is None else total + wgt * r
    return total


def ncc_map(image_ch: np.ndarray, template: np.ndarray, mask: np.ndarray | None, weights) -> np.ndarray:
    """Weighted sum over channels of zero-mean NCC maps (flat windows score 0)."""
    if mask is not None:
        return _masked_ncc(image_ch, template, mask, weights)
    total = None
    for c, wgt in enumerate(weights):
        if wgt == 0:
            continue
        t = np.ascontiguousarray(template[..., c])
        if t.std() < 1e-3:
            continue
        img = np.ascontiguousarray(image_ch[..., c])
        r = cv2.matchTemplate(img, t, cv2.TM_CCOEFF_NORMED)
        r = np.nan_to_num(r, nan=0.0, posinf=0.0, neginf=0.0)
        # Windows with (almost) no contrast in this channel carry no evidence: NCC there is noise.
        th, tw = t.shape
        mu = cv2.boxFilter(img, -1, (tw, th), anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        mu2 = cv2.boxFilter(img * img, -1, (tw, th), anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
        sd = np.sqrt(np.maximum(mu2 - mu * mu, 0.0))[: r.shape[0], : r.shape[1]]
        r = r * np.clip(sd / (0.5 * float(t.std())), 0.0, 1.0)
        total = wgt * r if total is None else total + wgt * r
    return total


def match_model(
    model: ObjectModel,
    image_ch: np.ndarray,
    search: tuple[int, int, int, int] | None,
    scales,
    weights,
    use_mask: bool = False,
) -> tuple[float, float, float, float]:
    """Best (x0, y0, scale, score) placement of the model's template in `image_ch`: (x0, y0) is
    where the template's top-left pixel centre lands, at `scale`."""
    h, w = image_ch.shape[:2]
    sx0, sy0, sx1, sy1 = search if search is not None else (0, 0, w, h)
    best = (0.0, 0.0, 1.0, -np.inf)
    th, tw = model.template.shape[:2]
    for s in scales:
        nw, nh = max(3, int(round(tw * s))), max(3, int(round(th * s)))
        t = cv2.resize(model.template, (nw, nh), interpolation=cv2.INTER_LINEAR)
        m = cv2.resize(model.mask.astype(np.uint8), (nw, nh), interpolation=cv2.INTER_NEAREST) if use_mask else None
        if t.ndim == 2:
            t = t[..., None]
        x0, y0 = max(sx0, 0), max(sy0, 0)
        x1, y1 = min(sx1 + nw, w), min(sy1 + nh, h)
        if x1 - x0 < nw + 2 or y1 - y0 < nh + 2:
            continue
        r = ncc_map(image_ch[y0:y1, x0:x1], t, m, weights)
        if r is None:
            continue
        yy, xx = np.unravel_index(int(np.argmax(r)), r.shape)
        if r[yy, xx] > best[3]:
            fx, fy = _subpixel(r, yy, xx)
            best = (x0 + fx, y0 + fy, nw / tw, float(r[yy, xx]))
    return best


def refine_points(
    model: ObjectModel,
    image_ch: np.ndarray,
    predicted: np.ndarray,
    scale: float,
    weights,
    radius: int | None = None,
    search: int = 4,
    scales=(0.9, 0.95, 1.0, 1.05, 1.1, 1.15),
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point refinement: a patch of the model's template around each point, searched within
    `search` px of the object-level prediction (the object's parts may scale differently, e.g. a
    gripper's tips lie nearer than its wrist). Returns refined points and their NCC scores."""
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
        # Where the patch's top-left would land if the point were exactly at its prediction.
        best = (None, -np.inf)
        for f in scales:
            s = scale * f
            ox = predicted[i, 0] - ((pu - x0) + 0.5) * s + 0.5
            oy = predicted[i, 1] - ((pv - y0) + 0.5) * s + 0.5
            box = (int(np.floor(ox)) - search, int(np.floor(oy)) - search,
                   int(np.floor(ox)) + search + 1, int(np.floor(oy)) + search + 1)
            x, y, s2, sc = match_model(sub, image_ch, box, [s], weights)
            if sc > best[1]:
                best = (place_points(sub, x, y, s2)[0], sc)
        if best[0] is not None:
            out[i], scores[i] = best
    return out, scores


def place_points(model: ObjectModel, x0: float, y0: float, scale: float) -> np.ndarray:
    """Pixel-centre convention: a template pixel p lands at (p + 0.5) * s - 0.5 from the top-left."""
    return (model.points_rel + 0.5) * scale - 0.5 + np.array([x0, y0], np.float32)


def check_options(opts: dict, other: str) -> None:
    """Options meant for the other classical backend are ignored; anything else is an error."""
    import importlib
    import inspect

    module, cls = other.split(":")
    known = set(inspect.signature(getattr(importlib.import_module(module), cls).__init__).parameters)
    unknown = sorted(set(opts) - known)
    if unknown:
        raise P3POError(f"unknown classical backend option(s) {unknown}: see `lerobot-p3po propagate --help`")


class ClassicalCorrespondence:
    """Annotation -> the same points on a new scene's frame (see the module docstring)."""

    def __init__(
        self, annotation, min_scale: float = 0.7, max_scale: float = 1.4, num_scales: int = 15, **tracker_opts
    ):
        # `--correspondence=classical --tracker=classical` share one options entry ("classical").
        check_options(tracker_opts, "lerobot_p3po.backends.classical_tracker:ClassicalTracker")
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
        self.scales = np.geomspace(min_scale, max_scale, num_scales)
        self.hue_min_score = 0.6
        self.refine = True
        self.refine_max_px = 4.0
        self.fine_weights = (1.0, 1.0, 1.0)
        self.last_scores: list[float] = []

    def __call__(self, image: np.ndarray) -> np.ndarray:
        lab = to_lab(image)
        out = np.zeros((self.num_points, 2), np.float32)
        self.last_scores = []
        for m in self.models:
            ch = channels(lab, m.hue_ab, m.chroma)
            if m.hue_ab is not None:
                # Coarse by the reference hue when the scene has it, else by colourfulness alone.
                x, y, s, sc = match_model(m, ch, None, self.scales, (0.0, 0.0, 1.0))
                if sc < self.hue_min_score:
                    x, y, s, sc = match_model(m, ch, None, self.scales, (0.0, 1.0, 0.0))
                weights = self.fine_weights
            else:
                weights = (1.0, 0.0)
                x, y, s, _ = match_model(m, ch, None, self.scales, weights)
            fine = [s * f for f in np.geomspace(0.96, 1.04, 5)]
            box = (int(x) - 4, int(y) - 4, int(x) + 5, int(y) + 5)
            x2, y2, s2, score = match_model(m, ch, box, fine, weights, use_mask=True)
            if np.isfinite(score):
                x, y, s = x2, y2, s2
            pred = place_points(m, x, y, s)
            if self.refine:
                ref, rs = refine_points(m, ch, pred, s, weights)
                ok = np.isfinite(rs) & (np.linalg.norm(ref - pred, axis=1) <= self.refine_max_px)
                pred[ok] = ref[ok]
            self.last_scores.append(score)
            out[m.index] = pred
        h, w = image.shape[:2]
        out[:, 0] = np.clip(out[:, 0], 0, w - 1)
        out[:, 1] = np.clip(out[:, 1], 0, h - 1)
        return out
