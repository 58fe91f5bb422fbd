"""The online keypoint pipeline (paper §IV-A), shared by the dataset processor and the policy.

Per episode: the first frame goes through semantic correspondence (annotation -> this scene),
every later frame through the point tracker, one frame per step, as at deployment. Each frame's
2D points are lifted to 3D with depth and the camera intrinsics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.errors import P3POError

# Depth readings outside this range are holes (0, NaN) or the far plane: never lifted from.
MIN_VALID_DEPTH_M, MAX_VALID_DEPTH_M = 0.05, 3.5
# The most an object's depth may change between two frames when occlusion is decided from depth.
MAX_DEPTH_STEP_M = 0.01


@dataclass
class KeypointFrame:
    points_2d: np.ndarray  # (K, 2) float32 pixels (u, v)
    points_3d: np.ndarray  # (K, 3) float32 metres, camera frame (or world frame, see `frame`)
    visible: np.ndarray  # (K,) bool


@dataclass
class PipelineSettings:
    """Backend choices; saved in datasets' meta and in policy checkpoints."""

    correspondence: str = "classical"  # classical | dift | dinov2
    tracker: str = "classical"  # classical | cotracker
    depth: str = "dataset"  # dataset (camera depth) | depth_anything | none (2D only: z = 0)
    frame: str = "camera"  # camera | world (needs extrinsics)
    depth_window: int = 2  # lifting reads the median valid depth in a (2w+1)^2 window
    # With depth, a point is occluded when every depth in its 3x3 window is this much nearer
    # than the point itself (the point's depth is carried from its last visible frame).
    occlusion_depth_m: float = 0.01
    options: dict = field(default_factory=dict)  # per-backend options, e.g. {"dift": {"t": 50}}

    def validate(self) -> PipelineSettings:
        from lerobot_p3po.backends import CORRESPONDENCE, DEPTH, TRACKERS

        for what, value, known in (
            ("correspondence", self.correspondence, CORRESPONDENCE),
            ("tracker", self.tracker, TRACKERS),
            ("depth", self.depth, (*DEPTH, "dataset", "none")),
        ):
            if value not in known:
                raise P3POError(f"unknown --{what}={value}: use one of {', '.join(known)}")
        if self.frame not in ("camera", "world"):
            raise P3POError(f"unknown frame '{self.frame}': use camera or world")
        return self


def lift_points(
    points_2d: np.ndarray,
    depth: np.ndarray,
    intrinsics: np.ndarray,
    window: int = 2,
    world_from_camera: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Back-projects (K, 2) pixels with a z-depth map (H, W) or (H, W, 1) in metres.

    Robust to holes and the far plane: each point takes the median of the valid depths in a
    (2*window+1)^2 window around its pixel (a point on a silhouette edge then reads the nearer
    surface it was clicked on, not the background behind it: the lower half of the valid values is
    used when the window straddles an edge). Returns (K, 3) points and a (K,) bool `valid`; a point
    with no valid depth nearby gets NaN.
    """
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    pts = np.asarray(points_2d, dtype=np.float64).reshape(-1, 2)
    z = np.full(len(pts), np.nan)
    for i, (u, v) in enumerate(pts):
        ui, vi = int(round(u)), int(round(v))
        if not (0 <= ui < w and 0 <= vi < h):
            continue
        win = d[max(vi - window, 0) : vi + window + 1, max(ui - window, 0) : ui + window + 1].ravel()
        win = win[np.isfinite(win) & (win > MIN_VALID_DEPTH_M) & (win < MAX_VALID_DEPTH_M)]
        if win.size == 0:
            continue
        win = np.sort(win)
        # An edge: the window mixes the clicked surface and what lies behind it; keep the near side.
        if win[-1] - win[0] > 0.02:
            win = win[: max(1, win.size // 2)]
        z[i] = np.median(win)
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


class KeypointPipeline:
    """Correspondence on an episode's first frame, tracking after it, lifting on every frame.

    Call `reset()` at every new episode, then the pipeline on each frame in order.
    """

    def __init__(self, annotation: Annotation, settings: PipelineSettings | None = None):
        from lerobot_p3po.backends import make_correspondence, make_depth, make_tracker

        self.annotation = annotation.validate()
        if annotation.image is None:
            raise P3POError("the annotation has no reference image: re-save it with `lerobot-p3po annotate`")
        self.settings = (settings or PipelineSettings()).validate()
        opts = self.settings.options
        self.correspondence = make_correspondence(
            self.settings.correspondence, annotation, **opts.get(self.settings.correspondence, {})
        )
        self.tracker = make_tracker(self.settings.tracker, annotation, **opts.get(self.settings.tracker, {}))
        d = self.settings.depth
        self.depth_model = None if d in ("dataset", "none") else make_depth(d, **opts.get(d, {}))
        self._last_3d: np.ndarray | None = None
        self._z_expect: np.ndarray | None = None
        self._first = True
        self._groups = getattr(self.tracker, "groups", None) or [np.arange(annotation.num_points)]

    @property
    def num_points(self) -> int:
        return self.annotation.num_points

    def reset(self) -> None:
        self._first = True
        self._last_3d = None
        self._z_expect = None

    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        intrinsics: np.ndarray | None,
        world_from_camera: np.ndarray | None = None,
    ) -> KeypointFrame:
        if self._first:
            self.annotation.check_image_size(*rgb.shape[:2], what="this camera's image")
            pts = np.asarray(self.correspondence(rgb), dtype=np.float32).reshape(-1, 2)
            vis = self.tracker.init(rgb, pts)
            self._first = False
        else:
            pts, vis = self.tracker.track(rgb)
        pts = np.asarray(pts, dtype=np.float32).reshape(-1, 2)
        vis = np.asarray(vis, dtype=bool).reshape(-1)
        p3, vis = self._lift_and_occlude(rgb, pts, vis, depth, intrinsics, world_from_camera)
        return KeypointFrame(pts, p3, vis)

    def lift(self, rgb, pts, depth, intrinsics, world_from_camera) -> np.ndarray:
        return self._lift_and_occlude(rgb, pts, np.ones(len(pts), bool), depth, intrinsics, world_from_camera)[0]

    def _lift_and_occlude(self, rgb, pts, vis, depth, intrinsics, world_from_camera):
        """Lifts the points; with depth, also decides occlusion the way depth sees it: a point is
        hidden when a surface lies in front of it (its 3x3 window is all nearer than the depth it
        is expected at). A hidden point is lifted at its expected depth, not the occluder's."""
        s = self.settings
        if s.depth == "none":
            out = np.zeros((len(pts), 3), np.float32)
            out[:, :2] = pts
            return out, vis
        if intrinsics is None:
            raise P3POError("lifting to 3D needs camera intrinsics: record them or use --depth=none")
        if s.depth == "dataset":
            if depth is None:
                raise P3POError("--depth=dataset but there is no depth image: use --depth=depth_anything or none")
        else:
            depth = self.depth_model(rgb)
        if s.frame == "world" and world_from_camera is None:
            raise P3POError("frame=world needs camera extrinsics: record them or use frame=camera")
        k = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3)
        t = None if s.frame == "camera" else np.asarray(world_from_camera, np.float64).reshape(4, 4)
        cam, valid = lift_points(pts, depth, k, s.depth_window, None)
        z = cam[:, 2].astype(np.float64)
        vis = vis.copy()
        if self._z_expect is None:
            # The points' depths on the first frame (a reading far from its object's median depth,
            # farther than the object's own extent, is an occluder or the background: take the
            # median), and each object's depth shift since then.
            self._z0 = np.where(valid, z, np.nan)
            fpx = float(k[0, 0])
            for g in self._groups:
                g = np.asarray(g)
                zg = self._z0[g]
                if not np.isfinite(zg).any():
                    continue
                med = float(np.nanmedian(zg))
                ext = max(float(np.ptp(pts[g], axis=0).max()) * med / fpx, 0.02) if len(g) > 1 else 0.02
                bad = ~np.isfinite(zg) | (np.abs(zg - med) > ext)
                zg[bad] = med
                self._z0[g] = zg
            self._dz = np.zeros(len(self._groups))
            self._z_expect = self._z0.copy()
        else:
            nearest = _window_max_depth(depth, pts, OCC_WINDOW, OCC_QUANTILE)
            expect = np.full(len(pts), np.nan)
            for gi, g in enumerate(self._groups):
                g = np.asarray(g)
                expect[g] = self._z0[g] + self._dz[gi]
            hidden = np.isfinite(expect) & (nearest < expect - s.occlusion_depth_m)
            vis &= ~hidden
            # An object's depth shift: the median over its unhidden points (robust to a point whose
            # window reads the background or a neighbour), from at least half of them, and by at
            # most MAX_DEPTH_STEP_M a frame (objects do not jump).
            for gi, g in enumerate(self._groups):
                g = np.asarray(g)
                ok = g[~hidden[g] & valid[g] & np.isfinite(self._z0[g])]
                if len(ok) and 2 * len(ok) >= len(g):
                    new = float(np.median(z[ok] - self._z0[ok]))
                    self._dz[gi] += float(np.clip(new - self._dz[gi], -MAX_DEPTH_STEP_M, MAX_DEPTH_STEP_M))
                expect[g] = self._z0[g] + self._dz[gi]
            self._z_expect = expect
            # Hidden points, and readings far from the object's depth, are lifted at the expected depth.
            use = np.isfinite(expect) & (hidden | ~valid | (np.abs(z - expect) > 2 * s.occlusion_depth_m))
            if use.any():
                cam[use] = geometry.unproject(pts[use], expect[use], k).astype(np.float32)
                valid = valid | use
        p3 = cam if t is None else geometry.camera_to_world(cam, t).astype(np.float32)
        # A point without depth (hole, far plane) keeps its last 3D position, never NaN/garbage.
        if self._last_3d is not None:
            p3[~valid] = self._last_3d[~valid]
        p3 = np.nan_to_num(p3, nan=0.0).astype(np.float32)
        self._last_3d = p3.copy()
        return p3, vis
