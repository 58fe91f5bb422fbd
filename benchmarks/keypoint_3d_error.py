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


root = sys.argv[1] if len(sys.argv) > 1 else "benchmarks/out/xarm_lift_kp"
t = pq.read_table(sorted(glob.glob(root + "/data/*/*.parquet"))).to_pandas()
features = json.load(open(root + "/meta/info.json"))["features"]
feat = features["observation.keypoints"]
landmark_names = features["observation.landmarks_visible"]["names"]  # the recorded task's landmarks
if feat["info"]["frame"] != "camera":
    sys.exit("compare camera-frame keypoints (propagate --frame=camera)")
labels = feat["info"]["p3po_annotation"]["labels"]
idx = [landmark_names.index(n) for n in feat["info"]["p3po_annotation"]["landmarks"]]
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

# The object's turn as the points give it: the direction between two diagonal top corners (the
# grasp axis follows from it), against the ground truth's; what a policy must read the wrist's yaw from.
pair = [labels.index(n) for n in ("object_top_corner_pp", "object_top_corner_mm") if n in labels]
if len(pair) == 2:
    d_kp, d_gt = kp[:, pair[0]] - kp[:, pair[1]], gt[:, pair[0]] - gt[:, pair[1]]
    norms = np.linalg.norm(d_kp, axis=-1) * np.linalg.norm(d_gt, axis=-1)
    cos = np.sum(d_kp * d_gt, -1) / np.maximum(norms, 1e-9)
    turn = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    first = t["frame_index"].values == 0
    t0 = turn[first]
    print(f"\nobject_top_corner_pp - object_top_corner_mm direction error (3D, degrees): every frame median "
          f"{np.median(turn):.1f}, p90 {np.percentile(turn, 90):.1f}; first frames median {np.median(t0):.1f}, "
          f"p90 {np.percentile(t0, 90):.1f}, over 15 degrees on {int(np.sum(t0 > 15))} of {len(t0)} episodes")

# Before the grasp and after it: the object at rest (its first point within 3 mm of where it stood on
# the episode's first frame), where the policy aims the hand, and moved (carried), where the fingers
# cover its top. The depth (z) error apart: what lifting adds to the tracker's pixels.
episodes = t["episode_index"].values
start = {e: gt[np.argmax(episodes == e), 0] for e in np.unique(episodes)}
rest = np.linalg.norm(gt[:, 0] - np.stack([start[e] for e in episodes]), axis=-1) < 0.003
print(f"\n| point | depth (z) error, object at rest ({rest.sum()} frames): median / p90 cm "
      f"| moved ({(~rest).sum()} frames): median / p90 cm |")
print("|---|---|---|")
for i, n in enumerate(labels):
    a, b = err_z[rest, i], err_z[~rest, i]
    moved = f"{med(b)} / {np.percentile(b, 90):.2f}" if b.size else "-"
    print(f"| {n} | {med(a)} / {np.percentile(a, 90):.2f} | {moved} |")
