"""Keypoint sources: how a deployed policy gets its points from what the env shows it.

    source = make_keypoint_source(kind, annotation, settings)
    source.reset()                          # a new episode (policy.reset(), which lerobot-eval calls)
    keypoints = source(observation)         # one step: LeRobot's observation batch -> (B, K*3) float32

`pipeline` runs correspondence (an episode's first frame), tracking and lifting on each annotated
camera with the same code as `propagate`, one MultiCameraPipeline per env of the batch. Each camera
is read under LeRobot's key (`observation.image`, or `observation.images.<name>` when the env has
several) with its depth and calibration beside it (lerobot_p3po.cameras). The sims add their
ground-truth oracles (`landmarks`, lerobot_p3po.sims.oracle) for upper-bound benchmarks.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np
import torch

from lerobot_p3po.cameras import OBS_IMAGE, keys_of
from lerobot_p3po.errors import P3POError

OBS_DEPTH = keys_of(OBS_IMAGE).depth
OBS_INTRINSICS, OBS_EXTRINSICS = keys_of(OBS_IMAGE).intrinsics, keys_of(OBS_IMAGE).extrinsics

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


def env_cameras(observation: dict) -> list[str]:
    """The camera keys of a LeRobot observation batch (colour images: (B, 3, H, W))."""
    return sorted(k for k, v in observation.items()
                  if k == OBS_IMAGE or (k.startswith("observation.images.") and v.ndim == 4 and v.shape[1] == 3))


class CameraKeypoints:
    """Correspondence + tracking + lifting on the env's cameras, one pipeline per env of the batch."""

    def __init__(self, annotation, settings):
        self.annotation, self.settings = annotation, settings
        self.cameras = annotation.camera_names
        self.pipelines: list = []

    def reset(self) -> None:
        for p in self.pipelines:
            p.reset()

    def _check(self, observation: dict) -> None:
        s = self.settings
        missing = [c for c in self.cameras if c not in observation]
        if missing:
            raise P3POError(
                f"the policy was trained on camera(s) {', '.join(self.cameras)} but the env gives "
                f"{', '.join(env_cameras(observation)) or 'no camera'}: make the env render {', '.join(missing)} "
                "(xArm: --env.cameras=)"
            )
        for c in self.cameras:
            keys = keys_of(c)
            if s.depth == "dataset" and keys.depth not in observation:
                raise P3POError(
                    f"the policy lifts keypoints with the camera's depth but the env gives no {keys.depth}: "
                    "use --env.render_depth=true"
                )
            if s.depth != "none" and keys.intrinsics not in observation:
                raise P3POError(f"the policy lifts keypoints to 3D but the env gives no {keys.intrinsics}")
            if s.depth != "none" and s.frame == "world" and keys.extrinsics not in observation:
                raise P3POError(f"the policy's keypoints are in the world frame but the env gives no {keys.extrinsics}")

    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        from lerobot_p3po.pipeline import MultiCameraPipeline

        first = self.cameras[0]
        b = observation[first].shape[0] if first in observation else 0
        if len(self.pipelines) != b or b == 0:
            self._check(observation)
            self.pipelines = [MultiCameraPipeline(self.annotation, self.settings) for _ in range(b)]
        out = []
        for i, pipe in enumerate(self.pipelines):
            rgb, depth, k, t = {}, {}, {}, {}
            for c in self.cameras:
                keys = keys_of(c)
                # LeRobot hands images as float (C, H, W) in [0, 1]: back to the uint8 RGB the camera gave.
                img = (observation[c][i].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8)
                rgb[c] = img.cpu().numpy()
                depth[c] = numpy_of(observation, keys.depth, i)
                k[c] = numpy_of(observation, keys.intrinsics, i, (3, 3))
                t[c] = numpy_of(observation, keys.extrinsics, i, (4, 4))
            frame = pipe(rgb, depth, k, t)
            out.append(torch.from_numpy(np.asarray(frame.points_3d, np.float32).reshape(-1)))
        return torch.stack(out)
