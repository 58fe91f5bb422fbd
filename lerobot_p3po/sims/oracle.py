"""The sims' ground-truth keypoint source (`--policy.keypoints_source=landmarks`): the exact 3D
positions of the annotated landmarks (`observation.landmarks_3d`, camera frame, hidden or not)
instead of correspondence + tracking + lifting, on the xArm sim and on MetaWorld (both envs give
every landmark of their fixed list). The upper bound of the propagation, for benchmarks; train it on
a dataset whose keypoints are the same ground truth (benchmarks/make_oracle_dataset.py). With several
cameras each point is read from its own camera's landmark columns (lerobot_p3po.cameras).
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_p3po import geometry
from lerobot_p3po.cameras import keys_of
from lerobot_p3po.errors import P3POError
from lerobot_p3po.keypoint_source import numpy_of


def _sim_landmarks():
    """Each sim's ordered landmark names (its env's landmark vector), imported when asked for."""
    from lerobot_p3po.sims.xarm.place import PLACE_LANDMARK_NAMES

    yield PLACE_LANDMARK_NAMES  # the lift's landmarks, then the place task's target
    from lerobot_p3po.sims.metaworld.config import require_metaworld

    require_metaworld()
    from lerobot_p3po.sims.metaworld.env import LANDMARK_NAMES

    yield LANDMARK_NAMES


def landmark_indices(annotation) -> list[int]:
    """Positions in the env's landmark vector of the points the annotation was made from."""
    if not annotation.landmarks:
        raise P3POError(
            "--policy.keypoints_source=landmarks needs an annotation made from the sim's landmarks "
            "(Annotation.landmarks is empty): use --policy.keypoints_source=pipeline"
        )
    known = []
    for names in _sim_landmarks():
        if all(n in names for n in annotation.landmarks):
            return [names.index(n) for n in annotation.landmarks]
        known += names
    unknown = [n for n in annotation.landmarks if n not in known]
    raise P3POError(f"landmarks {unknown or annotation.landmarks} are not one sim's: use names of {', '.join(known)}")


class LandmarkOracle:
    """KeypointSource: the annotated landmarks' exact positions, in the pipeline's frame."""

    def __init__(self, annotation, settings):
        self.index, self.settings = landmark_indices(annotation), settings
        self.cameras = annotation.point_cameras

    def reset(self) -> None:
        pass

    def _point(self, observation: dict, i: int, k: int) -> np.ndarray:
        """Env i's ground truth of annotation point k, on that point's camera."""
        keys = keys_of(self.cameras[k])
        if keys.landmarks_px not in observation or keys.landmarks_3d not in observation:
            raise P3POError(
                f"--policy.keypoints_source=landmarks needs an env with ground-truth landmarks "
                f"({keys.landmarks_px} and {keys.landmarks_3d}): use --env.type=xarm or metaworld_rgbd, with the "
                "policy's cameras"
            )
        j = self.index[k]
        if self.settings.depth == "none":  # the pipeline's 2D-only keypoints: (u, v, 0)
            return np.array([*numpy_of(observation, keys.landmarks_px, i, (-1, 2))[j], 0.0])
        p3 = numpy_of(observation, keys.landmarks_3d, i, (-1, 3)).astype(np.float64)[j]
        if self.settings.frame == "world":
            t = numpy_of(observation, keys.extrinsics, i, (4, 4))
            if t is None:
                raise P3POError("world-frame keypoints need the env's camera_extrinsics: "
                                "use --env.type=xarm or metaworld_rgbd")
            p3 = geometry.camera_to_world(p3[None], t)[0]
        return p3

    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        px = keys_of(self.cameras[0]).landmarks_px
        n = observation[px].shape[0] if px in observation else 1
        out = [np.stack([self._point(observation, i, k) for k in range(len(self.index))]) for i in range(n)]
        return torch.from_numpy(np.asarray(out, np.float32).reshape(n, -1))
