"""The sims' ground-truth keypoint source (`--policy.keypoints_source=landmarks`): the exact 3D
positions of the annotated landmarks (`observation.landmarks_3d`, camera frame, hidden or not)
instead of correspondence + tracking + lifting, on the xArm sim and on MetaWorld (both envs give
every landmark of their fixed list). The upper bound of the propagation, for benchmarks; train it on
a dataset whose keypoints are the same ground truth (benchmarks/make_oracle_dataset.py).
"""

from __future__ import annotations

import numpy as np
import torch

from lerobot_p3po import geometry
from lerobot_p3po.dataset.columns import LANDMARKS_3D, LANDMARKS_PX
from lerobot_p3po.errors import P3POError
from lerobot_p3po.keypoint_source import OBS_EXTRINSICS, numpy_of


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

    def reset(self) -> None:
        pass

    def __call__(self, observation: dict[str, torch.Tensor]) -> torch.Tensor:
        if LANDMARKS_PX not in observation or LANDMARKS_3D not in observation:
            raise P3POError(
                "--policy.keypoints_source=landmarks needs an env with ground-truth landmarks "
                "(observation.landmarks_px and landmarks_3d): use --env.type=xarm or metaworld_rgbd"
            )
        out = []
        for i in range(observation[LANDMARKS_PX].shape[0]):
            if self.settings.depth == "none":  # the pipeline's 2D-only keypoints: (u, v, 0)
                pts = numpy_of(observation, LANDMARKS_PX, i, (-1, 2))[self.index]
                p3 = np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1)
            else:
                p3 = numpy_of(observation, LANDMARKS_3D, i, (-1, 3)).astype(np.float64)[self.index]
                if self.settings.frame == "world":
                    t = numpy_of(observation, OBS_EXTRINSICS, i, (4, 4))
                    if t is None:
                        raise P3POError("world-frame keypoints need the env's camera_extrinsics: "
                                        "use --env.type=xarm or metaworld_rgbd")
                    p3 = geometry.camera_to_world(p3, t)
            out.append(torch.from_numpy(np.asarray(p3, np.float32).reshape(-1)))
        return torch.stack(out)
