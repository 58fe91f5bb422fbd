"""Semantic correspondence (paper §IV-A): the annotated points, found again on the first frame of a
new episode (another scene, object instance or position).

    Correspondence(annotation, options)(image (H, W, 3) uint8 RGB) -> (K, 2) float pixels

`classical` (weight-free, the default) learns object templates from the annotated frame; `dift`
and `dinov2` match deep features (extras `[dift]`, `[dino]`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from lerobot_p3po.registry import build

BACKENDS = {
    "classical": "lerobot_p3po.correspondence.classical:ClassicalCorrespondence",
    "dift": "lerobot_p3po.correspondence.dift:DIFTCorrespondence",
    "dinov2": "lerobot_p3po.correspondence.dinov2:DINOv2Correspondence",
}


class Correspondence(Protocol):
    def __call__(self, image: np.ndarray) -> np.ndarray: ...


def make_correspondence(name: str, annotation, options: dict | None = None) -> Correspondence:
    return build(BACKENDS, "correspondence", name, annotation, options)
