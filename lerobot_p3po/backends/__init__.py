"""Registry of the vision backends: semantic correspondence, point tracking, monocular depth.

Protocols (every backend is built from the annotation, so it can learn from the reference frame):
  Correspondence(annotation, **opts)(image (H,W,3) uint8 RGB) -> (K, 2) float pixels
  Tracker(annotation, **opts).init(image, points (K,2)) -> visible (K,) bool
  Tracker.track(image) -> (points (K,2), visible (K,) bool)      one frame per call, online
  DepthEstimator(**opts)(image) -> (H, W) float32 metric z-depth
Deep backends import their heavy packages lazily and fail with a one-line P3POError that says how
to get the extra or the weights.
"""

from __future__ import annotations

import importlib

from lerobot_p3po.errors import P3POError

# name -> "module:Class"
CORRESPONDENCE = {
    "classical": "lerobot_p3po.backends.classical_correspondence:ClassicalCorrespondence",
    "dift": "lerobot_p3po.backends.dift:DIFTCorrespondence",
    "dinov2": "lerobot_p3po.backends.dinov2:DINOv2Correspondence",
}
TRACKERS = {
    "classical": "lerobot_p3po.backends.classical_tracker:ClassicalTracker",
    "cotracker": "lerobot_p3po.backends.cotracker:CoTrackerOnline",
}
DEPTH = {
    "depth_anything": "lerobot_p3po.backends.depth_anything:DepthAnythingDepth",
}


def _load(table: dict[str, str], what: str, name: str):
    if name not in table:
        raise P3POError(f"unknown {what} backend '{name}': use one of {', '.join(table)}")
    module, cls = table[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_correspondence(name: str, annotation, **opts):
    return _load(CORRESPONDENCE, "correspondence", name)(annotation, **opts)


def make_tracker(name: str, annotation, **opts):
    return _load(TRACKERS, "tracker", name)(annotation, **opts)


def make_depth(name: str, **opts):
    return _load(DEPTH, "depth", name)(**opts)
