"""An object's template lifted to 3D, for the classical tracker's turns about the world's vertical.

A wrist's yaw seen by an oblique camera is no turn of the image: the hand's far finger swings
behind the near one along an ellipse, and a template that only shifts, scales and turns in the image
leaves the far fingertip 7-14 px off once the wrist has turned 20-40 degrees (benchmarks/RESULTS.md,
forty-fourth session). So an object of 2+ points is lifted once, on the frame its model is learned,
with that frame's depth and intrinsics: its template samples and its points become 3D offsets from
its template's origin. Turned about the world's vertical (the camera's extrinsics give its direction)
through the middle of its points and projected where the object is now, they give the template
offsets and point offsets of any turn. Its distance on a later frame is read off that frame's depth
(`depth`), so the tracker need not search its size.

Two things the depth image does not say, and the choices made:
- A point seen beside a nearer surface reads that surface (the far finger's tip, a 1 px sliver beside
  the palm, reads the palm 8 cm nearer). An object's points are taken to lie at one height, that of
  its lowest point: fingertips, a flat top's centre and corners, a coaster's centre and rim do; the
  misread point reads a surface above its own (the palm over a fingertip).
- The sides the template did not see stay unmodelled: the samples are what the first frame showed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lerobot_p3po.geometry import project, unproject

# An object's depth is read where this share of its samples agree within this many metres. A hand's
# samples agree 0.66-0.96 within 2 cm on the xArm's turned lifts; one whose first frame's silhouette took
# in the distractor it started over (seed 95403) falls from 0.9 to 0.1 as it leaves it (RESULTS.md,
# forty-fifth session).
DEPTH_TOL_M = 0.02
DEPTH_AGREE = 0.6
MIN_READINGS = 8  # fewer valid depth readings than this say nothing (no lift, no depth, no fit)


def about(axis: np.ndarray, angle: float) -> np.ndarray:
    """3x3 rotation by `angle` radians about the unit vector `axis` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], np.float64)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@dataclass
class Shape3D:
    """Camera-frame 3D offsets of an object's template samples (S, 3) and points (k, 3) from its
    template's origin, which lies at depth `z` on the first frame; `axis` is the offset of the turn's
    axis (the points' middle), `up` the world's vertical in the camera frame."""

    k: np.ndarray
    z: float
    up: np.ndarray
    samples: np.ndarray
    points: np.ndarray
    axis: np.ndarray
    inner: np.ndarray  # (S,) bool: the samples that read the object itself on the first frame

    def _readings(self, depth: np.ndarray, at: np.ndarray, q: np.ndarray, yaw: float) -> np.ndarray:
        """Each inner sample's depth reading less its turned offset's depth: the origin's depth it implies
        (valid readings only; the object's origin seen at image px `at`, its samples at `at + q`)."""
        px = np.asarray(at, np.float64) + np.asarray(q, np.float64)
        u = np.round(px[self.inner, 0]).astype(int)
        v = np.round(px[self.inner, 1]).astype(int)
        ok = (u >= 0) & (v >= 0) & (u < depth.shape[1]) & (v < depth.shape[0])
        d = depth[v[ok], u[ok]].astype(np.float64)
        dz = ((self.samples[self.inner][ok] - self.axis) @ about(self.up, yaw).T + self.axis)[:, 2]
        good = np.isfinite(d) & (d > 0)
        return d[good] - dz[good]

    def depth(self, depth: np.ndarray, at: np.ndarray, q: np.ndarray, yaw: float) -> float | None:
        """The depth of the object's origin on a frame with z-depth `depth`, its origin seen at image px
        `at` and its samples at `at + q` (their image offsets there): each inner sample's reading less its
        turned offset's depth, the median (a sample that now sees past the object or an occluder is
        outvoted). None with too few valid readings, or where they disagree: fewer than DEPTH_AGREE of
        them within DEPTH_TOL_M of the median (a silhouette that took in what the object started over)."""
        z = self._readings(depth, at, q, yaw)
        if len(z) < MIN_READINGS:
            return None
        m = float(np.median(z))
        return m if float((np.abs(z - m) < DEPTH_TOL_M).mean()) >= DEPTH_AGREE else None

    def agreement(self, depth: np.ndarray, at: np.ndarray, q: np.ndarray, yaw: float, tol: float) -> float:
        """The share of the inner samples whose readings (`_readings`) lie within `tol` of their median:
        how well the shape turned by `yaw` fits the depth image (a sample without a reading counts against)."""
        z = self._readings(depth, at, q, yaw)
        return 0.0 if len(z) < MIN_READINGS else float((np.abs(z - np.median(z)) < tol).sum() / self.inner.sum())

    @classmethod
    def lift(cls, depth: np.ndarray, k: np.ndarray, up: np.ndarray, mask: np.ndarray, box_origin: np.ndarray,
             origin: np.ndarray, samples: np.ndarray, points: np.ndarray) -> Shape3D | None:
        """The shape of an object whose silhouette `mask` (its box's pixels, the box at `box_origin`)
        and template origin `origin` (image px) are seen on a frame with z-depth `depth` (metres), with
        sample offsets `samples` (S, 2, from the origin) and points (k, 2, image px). None where the
        silhouette has too little valid depth to lift."""
        x0, y0 = int(box_origin[0]), int(box_origin[1])
        h, w = mask.shape
        z = depth[y0 : y0 + h, x0 : x0 + w][mask]
        z = z[np.isfinite(z) & (z > 0)]
        if len(z) < MIN_READINGS:
            return None
        lo, zc, hi = np.percentile(z, [5, 50, 95])

        def rays(px: np.ndarray) -> np.ndarray:  # (n, 2) image px -> (n, 3) camera rays with z = 1
            return unproject(px, np.ones(len(px)), k)

        def read(px: np.ndarray) -> np.ndarray:
            u = np.clip(np.round(px[:, 0]).astype(int), 0, depth.shape[1] - 1)
            v = np.clip(np.round(px[:, 1]).astype(int), 0, depth.shape[0] - 1)
            d = depth[v, u].astype(np.float64)
            return np.where(np.isfinite(d) & (d > 0), d, zc)

        c3 = rays(origin[None])[0] * zc
        # Samples: within the silhouette's depth range (its rim samples see what lies beyond it).
        zs = read(origin + samples)
        s3 = rays(origin + samples) * np.clip(zs, lo, hi)[:, None]
        # Points: on the horizontal plane through the lowest of them (the module's docstring).
        r = rays(points)
        p3 = r * np.clip(read(points), lo, hi)[:, None]  # a point a little off its object reads the table
        along = r @ up
        if np.all(np.abs(along) > 1e-3):  # no ray runs level with the plane
            p3 = r * (float((p3 @ up).min()) / along)[:, None]
        return cls(np.asarray(k, np.float64), float(zc), np.asarray(up, np.float64), s3 - c3, p3 - c3,
                   (p3 - c3).mean(0), (zs >= lo) & (zs <= hi))

    def offsets(self, x: np.ndarray, yaw: float, at: np.ndarray) -> np.ndarray:
        """Image offsets from the template's origin of the 3D offsets `x` (this shape's `samples` or
        `points`), the object turned by `yaw` radians about the world's vertical, its origin seen at image
        px `at` (at the first frame's depth: the tracker's scale stands for the change of depth)."""
        c3 = unproject(np.asarray(at, np.float64)[None], np.array([self.z]), self.k)[0]
        turned = c3 + self.axis + (x - self.axis) @ about(self.up, yaw).T
        return (project(turned, self.k) - project(c3[None], self.k)).astype(np.float32)
