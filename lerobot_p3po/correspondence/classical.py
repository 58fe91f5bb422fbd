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

The object models (lerobot_p3po.imaging) are shared with the `classical` tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from lerobot_p3po.errors import P3POError
from lerobot_p3po.imaging import ObjectModel, build_model, channels, group_points, to_lab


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
    refine_max_px: float = 4.0
    """A point's own patch may move it at most this far from the object-level placement."""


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
        self.last_scores: list[float] = []

    def __call__(self, image: np.ndarray) -> np.ndarray:
        lab = to_lab(image)
        out = np.zeros((self.num_points, 2), np.float32)
        self.last_scores = []
        for m in self.models:
            if m.flat:
                # Flat background or table: nothing to match. The points stay where they were
                # clicked (with a fixed camera, the background is where it was).
                out[m.index] = place_points(m, m.box[0], m.box[1], 1.0)
                self.last_scores.append(-np.inf)
                continue
            ch = channels(lab, m.hue_ab, m.chroma)
            if m.hue_ab is not None:
                # Coarse by the reference hue when the scene has it, else by colourfulness alone.
                x, y, s, sc = match_model(m, ch, None, self.scales, (0.0, 0.0, 1.0))
                if sc < self.options.hue_min_score:
                    x, y, s, sc = match_model(m, ch, None, self.scales, (0.0, 1.0, 0.0))
                weights = (1.0, 1.0, 1.0)  # lightness, chroma, hue
            else:
                weights = (1.0, 0.0)
                x, y, s, sc = match_model(m, ch, None, self.scales, weights)
            if not np.isfinite(sc):  # the template fits the image at no scale: start from the click
                x, y, s = m.box[0], m.box[1], 1.0
            fine = [s * f for f in np.geomspace(0.96, 1.04, 5)]
            box = (int(x) - 4, int(y) - 4, int(x) + 5, int(y) + 5)
            x2, y2, s2, score = match_model(m, ch, box, fine, weights, use_mask=True)
            if np.isfinite(score):
                x, y, s = x2, y2, s2
            pred = place_points(m, x, y, s)
            ref, rs = refine_points(m, ch, pred, s, weights)
            ok = np.isfinite(rs) & (np.linalg.norm(ref - pred, axis=1) <= self.options.refine_max_px)
            pred[ok] = ref[ok]
            self.last_scores.append(score)
            out[m.index] = pred
        h, w = image.shape[:2]
        out[:, 0] = np.clip(out[:, 0], 0, w - 1)
        out[:, 1] = np.clip(out[:, 1], 0, h - 1)
        return out
