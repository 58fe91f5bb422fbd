"""The image baselines' training set: the same demonstrations with only RGB + state + action.

    .venv/bin/python benchmarks/make_image_dataset.py SRC_ROOT DST_ROOT

LeRobot's built-in policies take every numeric observation.* column as a state input and every
video as a camera: ACT must not see depth or the sim's ground-truth landmarks.
"""

import sys
from pathlib import Path

from lerobot.datasets.dataset_tools import remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset

DROP = ["observation.depth", "observation.landmarks_px", "observation.landmarks_visible", "observation.landmarks_3d"]

if __name__ == "__main__":
    src, dst = Path(sys.argv[1]), Path(sys.argv[2])
    if dst.exists():
        sys.exit(f"{dst} exists: remove it first")
    ds = LeRobotDataset("local/xarm_lift", root=src)
    remove_feature(ds, [k for k in DROP if k in ds.meta.features], output_dir=dst, repo_id="local/xarm_lift_rgb")
    print(f"wrote {dst}")
