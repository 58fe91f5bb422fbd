"""Lifting (paper §IV-A): tracked 2D points -> 3D, with a depth map and the camera intrinsics.

Each point reads the depth of its own surface (a window straddling a depth edge is split into
surfaces), carries its depth from frame to frame, and is flagged hidden when a surface lies in
front of where it should be. The same code runs in `propagate` and at deployment.
"""

from __future__ import annotations

import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.errors import P3POError
from lerobot_p3po.imaging import object_roi, salient_mask, to_lab

# Depth readings outside this range are holes (0, NaN) or the far plane: never lifted from.
MIN_VALID_DEPTH_M, MAX_VALID_DEPTH_M = 0.05, 3.5
# Depths further apart than this in one lifting window belong to different surfaces.
EDGE_DEPTH_M = 0.02
# The most a point's depth may change between two frames beyond its object's change. The xArm sim's
# gripper moves at most ~5 mm a frame in depth at 15 fps; MetaWorld's ~1 cm a frame at 80 fps, which
# a one-point object (a finger pad) at 1 cm could not follow: once rejected, its prediction stayed
# behind and it was flagged hidden for good. 2 cm: the xArm figures are unchanged (occlusion accuracy
# 0.944, 3D error p90 2.05 cm vs 2.08), MetaWorld's pads are followed.
MAX_DEPTH_STEP_M = 0.02
# A tracked point reads the depths within this of its last depth, not its window's whole surface: an
# occluder's slanted side (a finger coming down onto a cube) runs on from the point's surface without
# a depth gap, and the median of such a merged surface walked the object's top centre 4 cm out onto the
# fingers while it lay still (xArm place, the 47th session). Moving points read it too: a frame moves
# the xArm sim's surfaces at most ~5 mm in depth (a sloped finger pad lags by ~1-2 mm in median); one
# that moves more than the band (MetaWorld's pads, ~1 cm a frame; not re-measured) falls back to the
# surface rule.
TRACKED_BAND_M = 0.01


def lift_points(
    points_2d: np.ndarray,
    depth: np.ndarray,
    intrinsics: np.ndarray,
    window: int = 2,
    world_from_camera: np.ndarray | None = None,
    prefer_depth: np.ndarray | None = None,
    object_mask: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-projects (K, 2) pixels with a z-depth map (H, W) or (H, W, 1) in metres.

    Robust to holes and the far plane: each point reads the valid depths in a (2*window+1)^2 window
    around its pixel. A point with a `prefer_depth` (K,) (a tracked point's last depth) takes the
    median of those within TRACKED_BAND_M of it where there are any. Otherwise, when the window
    straddles a depth edge (its depths split into surfaces more than EDGE_DEPTH_M apart), the point's
    surface is, in this order of preference: the one nearest `prefer_depth` (surfaces do not jump),
    the one most covered by `object_mask` (H, W) bool (the point's object against its background),
    the one seen at the point's own pixel, the nearest. The point takes its surface's median depth.
    Returns (K, 3) points and a (K,) bool `valid`; a point with no valid depth nearby gets NaN.
    """
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    pts = np.asarray(points_2d, dtype=np.float64).reshape(-1, 2)
    z = np.full(len(pts), np.nan)
    for i, (u, v) in enumerate(pts):
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            continue
        box = (slice(max(vi - window, 0), vi + window + 1), slice(max(ui - window, 0), ui + window + 1))
        win = d[box]
        ok = np.isfinite(win) & (win > MIN_VALID_DEPTH_M) & (win < MAX_VALID_DEPTH_M)
        if not ok.any():
            continue
        if prefer_depth is not None and np.isfinite(prefer_depth[i]):
            near = ok & (np.abs(win - prefer_depth[i]) <= TRACKED_BAND_M)
            if near.any():  # a tracked point: the depths near its last one
                z[i] = float(np.median(win[near]))
                continue
        # Surfaces: the sorted valid depths split where consecutive values jump by > EDGE_DEPTH_M.
        vals = np.sort(win[ok])
        cuts = vals[1:][np.diff(vals) > EDGE_DEPTH_M]
        label = np.searchsorted(cuts, win, side="right")  # surface index of every window pixel
        members = [ok & (label == s) for s in range(len(cuts) + 1)]
        depths = [float(np.median(win[m])) for m in members]  # each surface's depth
        obj = object_mask[box] if object_mask is not None else None
        if len(members) == 1:
            pick = 0
        elif prefer_depth is not None and np.isfinite(prefer_depth[i]):
            pick = int(np.argmin([abs(dz - prefer_depth[i]) for dz in depths]))
        elif obj is not None and obj[ok].any():
            pick = int(np.argmax([obj[m].mean() for m in members]))
        elif ok[vi - box[0].start, ui - box[1].start]:
            pick = int(label[vi - box[0].start, ui - box[1].start])
        else:
            pick = 0
        z[i] = depths[pick]
    cam = geometry.unproject(pts, np.nan_to_num(z, nan=0.0), intrinsics)
    cam[np.isnan(z)] = np.nan
    out = cam if world_from_camera is None else geometry.camera_to_world(cam, world_from_camera)
    return out.astype(np.float32), ~np.isnan(z)


def _window_max_depth(depth: np.ndarray, points_2d: np.ndarray, window: int = 1, q: float | None = None) -> np.ndarray:
    """Farthest valid depth (or its q-quantile) in a (2w+1)^2 window around each point (inf where
    none: never hidden)."""
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    out = np.full(len(points_2d), np.inf)
    for i, (u, v) in enumerate(np.asarray(points_2d, np.float64)):
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            continue
        win = d[max(vi - window, 0) : vi + window + 1, max(ui - window, 0) : ui + window + 1].ravel()
        win = win[np.isfinite(win) & (win > MIN_VALID_DEPTH_M)]
        if win.size:
            out[i] = win.max() if q is None else np.quantile(win, q)
    return out


OCC_WINDOW, OCC_QUANTILE = 1, 0.75


def _object_mask(rgb: np.ndarray, pts: np.ndarray, groups) -> np.ndarray:
    """(H, W) bool: each group's object, the pixels around its points that stand out from the
    local background (the classical correspondence's saliency, weight-free)."""
    mask = np.zeros(rgb.shape[:2], bool)
    for g in groups:
        x0, y0, x1, y1 = object_roi(pts[np.asarray(g)], rgb.shape[:2])
        if x1 > x0 and y1 > y0:
            lab = to_lab(np.ascontiguousarray(rgb[y0:y1, x0:x1]))
            mask[y0:y1, x0:x1] |= salient_mask(lab, pts[np.asarray(g)] - (x0, y0))
    return mask


class PointLifter:
    """Per-episode lifting state: each point's depth, carried from frame to frame. `reset()` at every
    new episode; then call on each frame in order."""

    def __init__(self, groups: list[np.ndarray], depth_window: int = 2, occlusion_depth_m: float = 0.01):
        self._groups = [np.asarray(g) for g in groups]
        self.depth_window, self.occlusion_depth_m = depth_window, occlusion_depth_m
        self.reset()

    def reset(self) -> None:
        self._last_3d: np.ndarray | None = None
        self._z: np.ndarray | None = None  # each point's current depth (m)

    def forget(self, index) -> None:
        """Points that jumped (a re-detected object): their next reading is taken as it is."""
        if self._z is not None:
            self._z[np.asarray(index)] = np.nan

    def hold(self, index, z: np.ndarray) -> None:
        """Sets the depth the points `index` carry to the next frame (measured by other means)."""
        if self._z is not None:
            self._z[np.asarray(index)] = z

    def __call__(self, rgb, pts, vis, depth, intrinsics, world_from_camera=None):
        """(K, 2) points and their visibility on this frame -> (K, 3) points (camera frame, or world
        frame when `world_from_camera` is given) and the visibility as depth sees it.

        Each point carries its own depth from frame to frame. A reading is accepted when it is within
        MAX_DEPTH_STEP_M of the point's prediction (its last depth moved by its object's depth change
        this frame) and its own pixel is not nearer than its last depth by more than that (an
        occluder's edge over it); a point is hidden when a surface lies in front of its prediction
        (its 3x3 window is all nearer). Hidden points and rejected readings (the tracker slid onto the
        background or an occluder) are lifted at the prediction, not at what the pixel shows.
        """
        if intrinsics is None:
            raise P3POError("lifting to 3D needs camera intrinsics: record them in the camera's info, or use "
                            "--depth=none")
        k = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3)
        t = None if world_from_camera is None else np.asarray(world_from_camera, np.float64).reshape(4, 4)
        # On an edge, a tracked point stays on the surface it was on; a new one takes its object's.
        first = self._z is None
        cam, valid = lift_points(pts, depth, k, self.depth_window, None, prefer_depth=self._z,
                                 object_mask=_object_mask(rgb, pts, self._groups) if first else None)
        z = cam[:, 2].astype(np.float64)
        vis = vis.copy()
        if first:
            # First frame: the readings as they are; a point without one takes its object's median.
            self._z = np.where(valid, z, np.nan)
            for g in self._groups:
                g = np.asarray(g)
                if np.isfinite(self._z[g]).any():
                    self._z[g] = np.where(np.isfinite(self._z[g]), self._z[g], np.nanmedian(self._z[g]))
            use = ~valid & np.isfinite(self._z)
        else:
            # Predict: each object's depth change is the median change of its points whose reading
            # is consistent with their own last depth (robust to a point on an edge or occluded).
            pred = self._z.copy()
            # A point whose own pixel shows a surface nearer than its last depth by more than anything
            # moves in a frame has an occluder's edge over it (a finger coming down onto a cube): its
            # window then reads the occluder's slanted side, whose depths run on without a gap into the
            # point's own surface, and following that reading would walk the point out to the occluder.
            own = _window_max_depth(depth, pts, 0)  # the depth at its own pixel (inf: none)
            covered = np.isfinite(self._z) & (own < self._z - MAX_DEPTH_STEP_M)
            for g in self._groups:
                g = np.asarray(g)
                step = z[g] - self._z[g]
                ok = valid[g] & ~covered[g] & np.isfinite(step) & (np.abs(step) <= MAX_DEPTH_STEP_M)
                if ok.any():
                    pred[g] += float(np.median(step[ok]))
            nearest = _window_max_depth(depth, pts, OCC_WINDOW, OCC_QUANTILE)
            hidden = np.isfinite(pred) & (nearest < pred - self.occlusion_depth_m)
            vis &= ~hidden
            accept = valid & ~hidden & ~covered & (np.abs(z - pred) <= MAX_DEPTH_STEP_M)
            accept |= valid & ~np.isfinite(pred)  # no depth yet (forgotten): the reading as it is
            use = ~accept & np.isfinite(pred)
            self._z = np.where(accept, z, pred)
        if use.any():
            cam[use] = geometry.unproject(pts[use], self._z[use], k).astype(np.float32)
            valid = valid | use
        p3 = cam if t is None else geometry.camera_to_world(cam, t).astype(np.float32)
        # A point without depth (hole, far plane) keeps its last 3D position, never NaN/garbage.
        if self._last_3d is not None:
            p3[~valid] = self._last_3d[~valid]
        p3 = np.nan_to_num(p3, nan=0.0).astype(np.float32)
        self._last_3d = p3.copy()
        return p3, vis
