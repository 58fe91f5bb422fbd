"""The columns P3-PO adds to a LeRobotDataset, and the keys of what travels with them.

  observation.keypoints          float32 (K*3,)  names <label>.x/.y/.z: metres (camera or world
                                                 frame), or pixels with z = 0 (--depth=none);
                                                 several cameras: <camera>/<label>.x (front/handle.x)
  observation.keypoints_2d       float32 (K*2,)  names <label>.u/.v, pixels (OpenCV convention)
  observation.keypoints_visible  float32 (K,)    1 where the point is visible

The `info` of observation.keypoints carries the annotation (reference image included) under
INFO_ANNOTATION and the pipeline settings under INFO_PIPELINE: a policy trained on the dataset
copies both into its checkpoint, so deployment needs no other flag.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from lerobot_p3po.errors import P3POError

KEYPOINTS = "observation.keypoints"
KEYPOINTS_2D = "observation.keypoints_2d"
KEYPOINTS_VISIBLE = "observation.keypoints_visible"
INFO_ANNOTATION, INFO_PIPELINE = "p3po_annotation", "p3po_pipeline"
# The sims' ground truth (lerobot-p3po record): what score-keypoints and the oracle read.
LANDMARKS_PX = "observation.landmarks_px"
LANDMARKS_VISIBLE = "observation.landmarks_visible"
LANDMARKS_3D = "observation.landmarks_3d"


def keypoint_features(annotation, settings, camera: str) -> dict[str, dict]:
    """LeRobot feature descriptions of the three keypoint columns; a point's name is its label, or
    `<camera>/<label>` on an annotation with several cameras (Annotation.point_names)."""
    labels, cameras = annotation.point_names, annotation.camera_names
    frame = "each point's camera" if len(cameras) > 1 and settings.frame == "camera" else settings.frame
    unit = "pixels (u, v); z = 0 (--depth=none)" if settings.depth == "none" else f"metres, {frame} frame"
    return {
        KEYPOINTS: {
            "dtype": "float32", "shape": (3 * len(labels),), "names": [f"{lab}.{c}" for lab in labels for c in "xyz"],
            "info": {
                INFO_ANNOTATION: annotation.to_dict(with_image=True),
                INFO_PIPELINE: asdict(settings),
                "camera": camera,
                "cameras": cameras,
                "unit": unit,
                "frame": settings.frame,
            },
        },
        KEYPOINTS_2D: {"dtype": "float32", "shape": (2 * len(labels),),
                       "names": [f"{lab}.{c}" for lab in labels for c in "uv"]},
        KEYPOINTS_VISIBLE: {"dtype": "float32", "shape": (len(labels),), "names": list(labels)},
    }


def write_column_stats(root: Path, values: dict[str, np.ndarray], feats: dict[str, dict], eps: np.ndarray) -> None:
    """Adds the statistics of new columns (values per row, `eps` the rows' episodes) to root's
    stats.json: LeRobot's dataset_tools copy the source's statistics and compute none for added columns."""
    from lerobot.datasets.compute_stats import aggregate_stats, compute_episode_stats
    from lerobot.datasets.io_utils import load_stats, write_stats

    ep_stats = [compute_episode_stats({n: values[n][eps == e] for n in feats}, feats) for e in np.unique(eps)]
    stats = load_stats(root) or {}
    stats.update(aggregate_stats(ep_stats))
    write_stats(stats, root)


def read_info(root: Path, fix: str = "pass --dataset.root=DIR") -> dict:
    """meta/info.json of the dataset at `root`; a one-line error ending in `fix` when there is none."""
    path = Path(root) / "meta" / "info.json"
    if not path.is_file():
        raise P3POError(f"{root} is not a LeRobot dataset (no meta/info.json): {fix}")
    return json.loads(path.read_text())


def landmark_names(features: dict) -> list[str]:
    """The sim's ground-truth landmarks in the order of observation.landmarks_px (names `<name>.u/.v`)."""
    return [n.rsplit(".", 1)[0] for n in features[LANDMARKS_PX]["names"][::2]]


def read_columns(root: Path, columns: list[str]) -> dict[str, np.ndarray]:
    """Numeric columns of a dataset on disk, every row in file order, as numpy arrays ((N,) or (N, D))."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    table = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])
    out = {}
    for c in columns:
        values = table.column(c).to_numpy(zero_copy_only=False)
        out[c] = np.stack(values) if values.dtype == object else values
    return out
