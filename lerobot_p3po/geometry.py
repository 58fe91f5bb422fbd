"""Camera geometry shared by the sim, the dataset processor and the policy.

Conventions (OpenCV): pixel (u, v) has its origin at the centre of the top-left pixel, u to the
right, v down; the camera frame has x right, y down, z forward (metres). Intrinsics are the 3x3
matrix K; extrinsics are the 4x4 `world_from_camera` transform T (a camera-frame point p maps to
the world as T[:3, :3] @ p + T[:3, 3]).
"""

from __future__ import annotations

import numpy as np


def intrinsics_from_fovy(fovy_deg: float, height: int, width: int) -> np.ndarray:
    """Pinhole K of a camera with vertical field of view fovy and square pixels (MuJoCo's model)."""
    f = (height / 2.0) / np.tan(np.deg2rad(fovy_deg) / 2.0)
    # MuJoCo renders the image plane from edge to edge: pixel centres sit at (W-1)/2 ... in OpenCV's
    # centre-of-pixel convention the principal point is (W/2 - 0.5, H/2 - 0.5).
    return np.array([[f, 0.0, width / 2.0 - 0.5], [0.0, f, height / 2.0 - 0.5], [0.0, 0.0, 1.0]])


def world_to_camera(points_world: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 3) camera-frame points."""
    r, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    return (np.asarray(points_world) - t) @ r


def camera_to_world(points_cam: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 3) world points."""
    r, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    return np.asarray(points_cam) @ r.T + t


def project(points_cam: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points -> (N, 2) pixels (u, v)."""
    p = np.asarray(points_cam, dtype=np.float64)
    z = np.maximum(p[:, 2:3], 1e-9)
    return (p[:, :2] / z) * np.array([k[0, 0], k[1, 1]]) + np.array([k[0, 2], k[1, 2]])


def unproject(pixels: np.ndarray, depth: np.ndarray, k: np.ndarray) -> np.ndarray:
    """(N, 2) pixels and (N,) z-depths -> (N, 3) camera-frame points."""
    uv = np.asarray(pixels, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64).reshape(-1, 1)
    xy = (uv - np.array([k[0, 2], k[1, 2]])) / np.array([k[0, 0], k[1, 1]])
    return np.concatenate([xy * z, z], axis=1)


def landmark_visibility(depth: np.ndarray, points_cam: np.ndarray, px: np.ndarray, tolerance_m: float) -> np.ndarray:
    """(L,) float32, 1 where a landmark is visible: it projects inside the image, lies in front of the
    camera, and no rendered surface in the 3x3 pixels around its projection is more than
    `tolerance_m` in front of it (the sims' ground-truth visibility)."""
    d = depth[..., 0] if depth.ndim == 3 else depth
    h, w = d.shape
    vis = np.zeros(len(px), dtype=np.float32)
    for i, ((u, v), z) in enumerate(zip(px, points_cam[:, 2], strict=True)):
        if not np.isfinite(z) or z <= 0:
            continue
        ui, vi = int(round(u)), int(round(v))
        if 0 <= ui < w and 0 <= vi < h:
            win = d[max(vi - 1, 0) : vi + 2, max(ui - 1, 0) : ui + 2]
            vis[i] = float(win.max() >= z - tolerance_m)
    return vis
