"""3D error of a propagated keypoint dataset against the sim's ground truth, per point (markdown).

    .venv/bin/python benchmarks/keypoint_3d_error.py [KP_ROOT]   (default benchmarks/out/xarm_lift_kp)

Compares `observation.keypoints` (what the policy trains on) with `observation.landmarks_3d` (the
recorded ground truth, camera frame) on every frame: the error the oracle does not have.
"""

import glob
import json
import sys

import numpy as np
import pyarrow.parquet as pq

from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES

root = sys.argv[1] if len(sys.argv) > 1 else "benchmarks/out/xarm_lift_kp"
t = pq.read_table(sorted(glob.glob(root + "/data/*/*.parquet"))).to_pandas()
feat = json.load(open(root + "/meta/info.json"))["features"]["observation.keypoints"]
if feat["info"]["frame"] != "camera":
    sys.exit("compare camera-frame keypoints (propagate --frame=camera)")
labels = feat["info"]["p3po_annotation"]["labels"]
idx = [LANDMARK_NAMES.index(n) for n in feat["info"]["p3po_annotation"]["landmarks"]]
kp = np.stack(t["observation.keypoints"].values).reshape(len(t), -1, 3)
gt = np.stack(t["observation.landmarks_3d"].values).reshape(len(t), -1, 3)[:, idx]
vis = np.stack(t["observation.landmarks_visible"].values)[:, idx] > 0.5
err, err_z = np.linalg.norm(kp - gt, axis=-1) * 100, np.abs(kp[..., 2] - gt[..., 2]) * 100
same_ep = t["episode_index"].values[1:] == t["episode_index"].values[:-1]
jitter = np.linalg.norm(np.diff(kp - gt, axis=0), axis=-1)[same_ep] * 100  # frame-to-frame change


def med(x):
    return f"{np.median(x):.2f}" if x.size else "-"


print("| point | 3D error median cm | p90 cm | depth (z) error median cm | when visible: median cm "
      "| when hidden: median cm | frame-to-frame change of the error, median cm |")
print("|---|---|---|---|---|---|---|")
for i, n in enumerate(labels):
    print(f"| {n} | {med(err[:, i])} | {np.percentile(err[:, i], 90):.2f} | {med(err_z[:, i])} | "
          f"{med(err[vis[:, i], i])} | {med(err[~vis[:, i], i])} | {np.median(jitter[:, i]):.3f} |")
