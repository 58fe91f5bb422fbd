"""The image baselines' training set: the same demonstrations with only RGB + state + action, or with
the depth as a second camera (the paper's RGB-D image baseline).

    .venv/bin/python benchmarks/make_image_dataset.py SRC_ROOT DST_ROOT [--depth_image]

LeRobot's built-in policies take every numeric observation.* column as a state input and every
video as a camera: ACT must not see depth or the sim's ground-truth landmarks. With --depth_image
the recorded metric depth becomes `observation.images.depth`, a 3-channel image made by the xArm
env's own `depth_image` (so `lerobot-eval --env.depth_image=true` feeds the policy the same thing),
beside the colour as `observation.images.front`; SRC_ROOT must have been recorded with depth.
"""

import argparse
from pathlib import Path

import numpy as np
from lerobot.datasets.dataset_tools import remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from tqdm import tqdm

from lerobot_p3po.dataset.columns import read_columns
from lerobot_p3po.dataset.frames import episode_bounds, episode_frames
from lerobot_p3po.sims.xarm.env import depth_image

# What an image policy must not see: depth and the sim's ground truth, of one camera or of several
# (`observation.landmarks_px.<camera>`, `observation.images.<camera>_depth`).
DROP = ("observation.depth", "observation.landmarks_px", "observation.landmarks_visible", "observation.landmarks_3d")


def dropped(features) -> list[str]:
    return [k for k in features if k.startswith(DROP) or (k.startswith("observation.images.") and k.endswith("_depth"))]


def rgbd_dataset(src: LeRobotDataset, dst: Path) -> LeRobotDataset:
    """A copy of `src` with observation.images.front (its RGB), observation.images.depth (its depth
    as an image), state and action."""
    if "observation.depth" not in src.meta.features:
        raise SystemExit(f"{src.root} has no observation.depth: record it with --env.render_depth=true")
    h, w, _ = src.meta.features["observation.image"]["shape"]
    video = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    keep = ("observation.state", "action")
    feats = {"observation.images.front": video, "observation.images.depth": video}
    feats |= {k: {kk: src.meta.features[k][kk] for kk in ("dtype", "shape", "names")} for k in keep}
    out = LeRobotDataset.create(repo_id=src.repo_id + "_rgbd", fps=src.fps, features=feats, root=dst,
                                robot_type=src.meta.robot_type, use_videos=True)
    task = {int(i): name for name, i in src.meta.tasks["task_index"].items()}
    cols = read_columns(src.root, [*keep, "task_index", "index"])  # once, not a row at a time
    by_index = np.argsort(cols["index"])
    for ep in tqdm(range(src.meta.total_episodes), desc="episodes", unit="ep"):
        rgb, depth = episode_frames(src, ep, "observation.image", "observation.depth")
        lo, _ = episode_bounds(src, ep)
        for t in range(len(rgb)):
            r = by_index[lo + t]
            out.add_frame({"observation.images.front": rgb[t], "observation.images.depth": depth_image(depth[t]),
                           **{k: cols[k][r].astype(np.float32) for k in keep},
                           "task": task[int(cols["task_index"][r])]})
        out.save_episode()
    out.finalize()
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--depth_image", action="store_true", help="also the depth, as observation.images.depth")
    a = ap.parse_args()
    if a.dst.exists():
        raise SystemExit(f"{a.dst} exists: remove it first")
    ds = LeRobotDataset("local/xarm_lift", root=a.src)
    if a.depth_image:
        rgbd_dataset(ds, a.dst)
    else:
        remove_feature(ds, dropped(ds.meta.features), output_dir=a.dst, repo_id="local/xarm_lift_rgb")
    print(f"wrote {a.dst}")
