"""The keypoint oracle's training set: a propagated dataset whose `observation.keypoints` are replaced
by the sim's ground-truth 3D landmarks (`observation.landmarks_3d`) of the annotation's points.

    .venv/bin/python benchmarks/make_oracle_dataset.py KP_ROOT DST_ROOT

Trained with `--policy.keypoints_source=landmarks`, the policy reads the same ground truth online
(lerobot-eval), so oracle vs pipeline measures what propagation costs the policy.
"""

import json
import logging
import shutil
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.dataset_tools import modify_features
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot_p3po.dataset.columns import landmark_names, write_column_stats

from lerobot_p3po import geometry

KP, LM3D = "observation.keypoints", "observation.landmarks_3d"


def main(src: Path, dst: Path) -> None:
    if dst.exists():
        sys.exit(f"{dst} exists: remove it first")
    info = json.loads((src / "meta" / "info.json").read_text())
    feat = info["features"].get(KP)
    if feat is None or LM3D not in info["features"]:
        sys.exit(f"{src} needs {KP} (lerobot-p3po propagate) and {LM3D} (lerobot-p3po record)")
    ann, settings = feat["info"]["p3po_annotation"], feat["info"]["p3po_pipeline"]
    if not ann.get("landmarks") or settings["depth"] == "none":
        sys.exit("the oracle needs an annotation made with --from_landmarks and 3D keypoints")
    names = landmark_names(info["features"])  # the recorded landmarks, in column order (any sim)
    idx = [names.index(n) for n in ann["landmarks"]]

    ds = LeRobotDataset("local/oracle_src", root=src)
    table = ds.hf_dataset.with_format("numpy")
    lm = np.asarray(table[LM3D], np.float64).reshape(len(table), -1, 3)[:, idx]
    if settings["frame"] == "world":
        t = np.asarray(info["features"][feat["info"]["camera"]]["info"]["camera_extrinsics"]).reshape(4, 4)
        lm = geometry.camera_to_world(lm.reshape(-1, 3), t).reshape(lm.shape)
    values = lm.reshape(len(table), -1).astype(np.float32)
    eps = np.asarray(table["episode_index"])

    logging.getLogger("lerobot").setLevel(logging.WARNING)
    tmp = dst.with_name(dst.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    # modify_features refuses to add a name that exists: remove first, then add the oracle's column.
    stripped = modify_features(ds, remove_features=[KP], output_dir=tmp / "stripped", repo_id="local/oracle_tmp")
    modify_features(stripped, add_features={KP: (values, feat)}, output_dir=tmp / "dataset",
                    repo_id=f"local/{dst.name}")
    write_column_stats(tmp / "dataset", {KP: values}, {KP: feat}, eps)
    (tmp / "dataset").rename(dst)
    shutil.rmtree(tmp)
    print(f"wrote {dst}: {KP} = ground-truth {', '.join(ann['landmarks'])}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]))
