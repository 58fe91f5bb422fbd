"""Point tracking (paper §IV-A): the points of an episode's first frame, followed online, one frame
per call, with no look-ahead (the same code runs in `propagate` and at deployment).

    tracker = Tracker(annotation, options)
    visible = tracker.init(image, points (K, 2))          # the episode's first frame
    points, visible = tracker.track(image)                # every later frame
    tracker.groups                                        # which points move together (objects)
    tracker.relocate(image, points (k, 2), group)         # optional: restart a lost object there
    tracker.lost                                          # optional: (groups,) bool, objects it could
                                                          # not place this frame (held where they were)

`classical` (weight-free, the default) follows objects by their templates; `cotracker` is
CoTracker3 online through torch.hub.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from lerobot_p3po.registry import build

BACKENDS = {
    "classical": "lerobot_p3po.tracking.classical:ClassicalTracker",
    "cotracker": "lerobot_p3po.tracking.cotracker:CoTrackerOnline",
}


class Tracker(Protocol):
    groups: list[np.ndarray]
    """Index arrays of the points that belong to one object (lifting carries depth per object)."""

    def init(self, image: np.ndarray, points: np.ndarray) -> np.ndarray: ...

    def track(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def make_tracker(name: str, annotation, options: dict | None = None) -> Tracker:
    return build(BACKENDS, "tracker", name, annotation, options)
