"""Keypoint sources: how a deployed policy gets its points from what the env shows it.

    source = make_keypoint_source(kind, annotation, settings)
    source.reset()                          # a new episode (policy.reset(), which lerobot-eval calls)
    keypoints = source(observation)         # one step: LeRobot's observation batch -> (B, K*3) float32

`pipeline` runs correspondence (an episode's first frame), tracking and lifting on the camera with
the same code as `propagate`, one KeypointPipeline per env of the batch. The sims add their
ground-truth oracles (`landmarks`, lerobot_p3po.sims.oracle) for upper-bound benchmarks.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np
import torch

from lerobot_p3po.errors import P3POError

OBS_IMAGE = "observation.image"
OBS_DEPTH = "observation.depth"
OBS_INTRINSICS, OBS_EXTRINSICS = "observation.camera_intrinsics", "observation.camera_extrinsics"

SOURCES = {
    "pipeline": "lerobot_p3po.keypoint_source:CameraKeypoints",
    "landmarks": "lerobot_p3po.sims.oracle:LandmarkOracle",
}


class KeypointSource(Protocol):
    def reset(self) -> None: ...

    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor: ...


def make_keypoint_source(kind: str, annotation, settings) -> KeypointSource:
    if kind not in SOURCES:
        raise P3POError(f"unknown keypoints source '{kind}': use one of {', '.join(SOURCES)}")
    module, cls = SOURCES[kind].split(":")
    return getattr(importlib.import_module(module), cls)(annotation, settings)


def numpy_of(observation: dict, key: str, i: int, shape=None) -> np.ndarray | None:
    """Env i's value of `key` in a LeRobot observation batch, as numpy (None when absent)."""
    if key not in observation:
        return None
    a = observation[key][i].detach().cpu().numpy()
    return a.reshape(shape) if shape else a


class CameraKeypoints:
    """Correspondence + tracking + lifting on the env's camera, one pipeline per env of the batch."""

    def __init__(self, annotation, settings):
        self.annotation, self.settings = annotation, settings
        self.pipelines: list = []

    def reset(self) -> None:
        for p in self.pipelines:
            p.reset()

    def _check(self, observation: dict) -> None:
        s = self.settings
        if OBS_IMAGE not in observation:
            raise P3POError(f"the env gives no {OBS_IMAGE}: the policy computes its keypoints from that camera")
        if s.depth == "dataset" and OBS_DEPTH not in observation:
            raise P3POError(
                "the policy lifts keypoints with the camera's depth but the env gives no observation.depth: "
                "use --env.render_depth=true"
            )
        if s.depth != "none" and OBS_INTRINSICS not in observation:
            raise P3POError("the policy lifts keypoints to 3D but the env gives no observation.camera_intrinsics")
        if s.depth != "none" and s.frame == "world" and OBS_EXTRINSICS not in observation:
            raise P3POError("the policy's keypoints are in the world frame but the env gives no camera_extrinsics")

    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        from lerobot_p3po.pipeline import KeypointPipeline

        b = observation[OBS_IMAGE].shape[0] if OBS_IMAGE in observation else 0
        if len(self.pipelines) != b:
            self._check(observation)
            self.pipelines = [KeypointPipeline(self.annotation, self.settings) for _ in range(b)]
        out = []
        for i, pipe in enumerate(self.pipelines):
            # LeRobot hands images as float (C, H, W) in [0, 1]: back to the uint8 RGB the camera gave.
            rgb = (observation[OBS_IMAGE][i].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8)
            k = numpy_of(observation, OBS_INTRINSICS, i, (3, 3))
            t = numpy_of(observation, OBS_EXTRINSICS, i, (4, 4))
            frame = pipe(rgb.cpu().numpy(), numpy_of(observation, OBS_DEPTH, i), k, t)
            out.append(torch.from_numpy(np.asarray(frame.points_3d, np.float32).reshape(-1)))
        return torch.stack(out)
