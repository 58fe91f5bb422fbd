"""One episode of a trained P3-PO policy in a sim, with the points it saw drawn on every frame.

    policy, pre, post = load_policy(checkpoint)
    ok, raw, drawn = rollout(policy, pre, post, env, seed)   # frames as the camera gave them / with points
    write_mp4(side_by_side(raw, drawn), path, fps)

The same loop as lerobot-eval (LeRobot's preprocess_observation, the checkpoint's processors,
select_action), so the episode of seed S is the one lerobot-eval plays for that seed. The first
camera's points are drawn on its view, each in its annotation colour where the online tracker put it
(hollow when flagged hidden), the sim's ground-truth landmark as a cross.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from lerobot_p3po.errors import P3POError
from lerobot_p3po.visualize import draw


class _Recording:
    """Wraps a keypoint pipeline to keep the last frame's 2D points and visibility flags."""

    def __init__(self, inner):
        self.inner, self.last = inner, None

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __call__(self, *args):
        self.last = self.inner(*args)
        return self.last


def load_policy(checkpoint: str):
    """A P3-PO checkpoint (pretrained_model directory) and its processors, on the CPU."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_p3po.policies.p3po.modeling_p3po import P3POPolicy

    policy = P3POPolicy.from_pretrained(checkpoint).eval()
    if policy.config.keypoints_source != "pipeline":
        raise P3POError(f"{checkpoint} reads the sim's landmarks, not tracked points: use a pipeline checkpoint")
    pre, post = make_pre_post_processors(policy.config, pretrained_path=checkpoint,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    return policy, pre, post


def record_keypoints(policy) -> _Recording:
    """Gives `policy` (one env) a fresh keypoint pipeline that keeps its last frame (`.last`)."""
    from lerobot_p3po.pipeline import MultiCameraPipeline

    source = policy.keypoint_source()  # the camera keypoint source: one pipeline per env of the batch
    recording = _Recording(MultiCameraPipeline(source.annotation, source.settings))
    source.pipelines = [recording]
    return recording


def rollout(policy, pre, post, env, seed: int, max_steps: int = 250, scale: int = 3,
            trace: list | None = None) -> tuple[bool, list[np.ndarray], list[np.ndarray]]:
    """Plays one episode; returns (success, raw frames, frames with the tracked points drawn). With
    `trace` (a list), each frame appends (tracked points, their visibility flags, ground-truth pixels,
    ground-truth visibility) of the drawn camera's points, for tracing where an episode loses them."""
    from lerobot.envs.utils import preprocess_observation

    policy.reset()
    recording = record_keypoints(policy)
    ann = recording.annotation
    camera = ann.camera_names[0]  # the view drawn; its points only
    pick = ann.indices_of(camera)
    labels = [ann.labels[i] for i in pick]
    names = list(env.landmark_names)
    idx = [names.index(ann.landmarks[i]) for i in pick if ann.landmarks and ann.landmarks[i] in names]
    obs, _ = env.reset(seed=seed)
    raw, drawn = [], []
    for _ in range(max_steps):  # the bare env has no time limit (LeRobot wraps it in one)
        batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [env.task_description]})
        with torch.inference_mode():
            action = post(policy.select_action(batch))
        kp = recording.last
        gt = obs["landmarks_px"].reshape(-1, 2)[idx] if len(idx) == len(labels) else None
        px = obs["pixels"]  # one camera: an array; several: a dict by camera name (observation.images.<name>)
        image = px if isinstance(px, np.ndarray) else px[camera.removeprefix("observation.images.")]
        raw.append(cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST))
        drawn.append(draw(image, kp.points_2d[pick], kp.visible[pick], labels, gt, scale=scale))
        if trace is not None and gt is not None:
            trace.append((kp.points_2d[pick].copy(), kp.visible[pick].copy(), gt.copy(),
                          obs["landmarks_visible"].reshape(-1)[idx].astype(bool)))
        obs, _, terminated, truncated, info = env.step(action[0].cpu().numpy())
        if terminated or truncated:
            return bool(info["is_success"]), raw, drawn
    return False, raw, drawn


def side_by_side(left: list[np.ndarray], right: list[np.ndarray]) -> list[np.ndarray]:
    """Frames joined horizontally, a thin white line between them."""
    gap = np.full((left[0].shape[0], 4, 3), 255, np.uint8)
    return [np.concatenate([a, gap, b], 1) for a, b in zip(left, right, strict=True)]
