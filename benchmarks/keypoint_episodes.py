"""Per-episode keypoint error of the pipeline on a few episodes of a recorded sim dataset, for
trying pipeline settings without propagating (and writing) the whole dataset.

    python benchmarks/keypoint_episodes.py benchmarks/out/mw/door-open-v3/stock \
        benchmarks/out/mw/door-open-v3/annotation_stock.json --episodes 0,1,2,3 \
        [--settle_frames 1] [--tracker_options '{"motion_prior": 0.5}'] [--pipeline '{"redetect_far": 0}']

Prints, per episode and annotated point, the median pixel error and the share within 8 px on the
frames where the ground-truth landmark is visible (the dataset's `observation.landmarks_*`
columns, as score-keypoints reads them after a propagation). 2D only (`--depth=none`: no depth is
decoded, no lifting runs).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.columns import LANDMARKS_PX, LANDMARKS_VISIBLE, read_columns
from lerobot_p3po.dataset.frames import episode_frames
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", help="a dataset recorded by `lerobot-p3po record` (with landmark columns)")
    ap.add_argument("annotation")
    ap.add_argument("--episodes", default="0,1,2,3")
    ap.add_argument("--settle_frames", type=int, default=None, help="pipeline setting (default: the pipeline's)")
    ap.add_argument("--tracker_options", default="{}", help="tracker options, JSON (default: the tracker's)")
    ap.add_argument("--pipeline", default="{}", help="PipelineSettings fields, JSON (default: the pipeline's)")
    a = ap.parse_args(argv)
    ds = LeRobotDataset("local/probe", root=a.root)
    ann = Annotation.load(a.annotation)
    if not ann.landmarks:
        raise SystemExit(f"{a.annotation} names no landmarks: annotate it with --from_landmarks to score it")
    names = ds.meta.features[LANDMARKS_VISIBLE]["names"]
    cols = [names.index(n) for n in ann.landmarks]
    gt = read_columns(ds.root, [LANDMARKS_PX, LANDMARKS_VISIBLE, "episode_index", "frame_index"])
    extra = json.loads(a.pipeline) | ({} if a.settle_frames is None else {"settle_frames": a.settle_frames})
    pipe = KeypointPipeline(ann, PipelineSettings(depth="none", options={"tracker": json.loads(a.tracker_options)},
                                                  **extra))
    for ep in (int(e) for e in a.episodes.split(",")):
        rows = np.flatnonzero(gt["episode_index"] == ep)
        rows = rows[np.argsort(gt["frame_index"][rows])]
        truth = gt[LANDMARKS_PX][rows].reshape(len(rows), -1, 2)[:, cols]
        seen = gt[LANDMARKS_VISIBLE][rows].astype(bool)[:, cols]
        rgb, _ = episode_frames(ds, ep, ann.camera)
        pipe.reset()
        pts = np.stack([pipe(frame, None, None).points_2d for frame in rgb])
        err = np.linalg.norm(pts - truth, axis=-1)
        cells = [f"{n} {np.median(err[seen[:, k], k]):.1f} px ({np.mean(err[seen[:, k], k] < 8):.2f})"
                 if seen[:, k].any() else f"{n} -" for k, n in enumerate(ann.landmarks)]
        print(f"episode {ep} ({len(rows)} frames): " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
