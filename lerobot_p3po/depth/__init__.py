"""Depth for lifting (paper §IV-A): the camera's own depth (`--depth=dataset`, read by the dataset
I/O), none (`--depth=none`, 2D points), or a monocular metric estimate from the RGB frame:

    DepthEstimator(annotation, options)(image (H, W, 3) uint8 RGB) -> (H, W) float32 z-depth, metres
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from lerobot_p3po.registry import build

BACKENDS = {
    "depth_anything": "lerobot_p3po.depth.depth_anything:DepthAnythingDepth",
}
SOURCES = ("dataset", "none", *BACKENDS)  # every --depth= value


class DepthEstimator(Protocol):
    def __call__(self, image: np.ndarray) -> np.ndarray: ...


def make_depth(name: str, annotation=None, options: dict | None = None) -> DepthEstimator:
    return build(BACKENDS, "depth", name, annotation, options)
