"""Fingertip tracking under wrist turns (issue 13): the tracker's error against how much of the finger
the ground-truth pixel's neighbourhood shows, to tell a tracker failure from a landmark hidden
behind the palm.

    MUJOCO_GL=egl python benchmarks/fingertip_probe.py [--episodes 4 --first_seed 95000]

Tracking only: each episode is annotated from its own first frame's ground truth (the benchmark's 5
points, each finger its own object), on `[cube,box]` turned within +-90 degrees with the wrist
action. Each visible frame of a fingertip is binned by the share of the 5x5 pixels around its
ground-truth pixel that show the finger's own body (a MuJoCo segmentation render).
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_p3po.annotation import Annotation  # noqa: E402
from lerobot_p3po.sims.xarm import LANDMARK_NAMES  # noqa: E402
from lerobot_p3po.sims.xarm.env import XarmLiftEnv  # noqa: E402
from lerobot_p3po.sims.xarm.expert import run_expert_episode  # noqa: E402
from lerobot_p3po.tracking.classical import ClassicalTracker, ClassicalTrackerOptions  # noqa: E402

NAMES = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip", "right_fingertip"]
BINS = ((0.0, 0.2), (0.2, 0.6), (0.6, 1.01))
MAX_STEPS = 300  # the expert lifts within ~170 steps


def body_map(env: XarmLiftEnv) -> np.ndarray:
    """(H, W) body id seen at each pixel of the front camera (-1: nothing)."""
    r = env._renderer
    r.update_scene(env.data, camera=env._cam)
    r.enable_segmentation_rendering()
    geom = r.render()[..., 0].copy()
    r.disable_segmentation_rendering()
    return np.where(geom >= 0, env.model.geom_bodyid[np.clip(geom, 0, None)], -1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--first_seed", type=int, default=95000)
    ap.add_argument("--tracker_options", default="{}", help="ClassicalTrackerOptions fields, JSON")
    a = ap.parse_args()
    sel = [LANDMARK_NAMES.index(n) for n in NAMES]
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=90, control_yaw=True)
    rows = []  # (finger, share on the finger, error px)
    for seed in range(a.first_seed, a.first_seed + a.episodes):
        frames = []

        def keep(obs, _action, frames=frames):
            px = obs["landmarks_px"].reshape(-1, 2)[sel]
            frames.append((obs["pixels"].copy(), px, obs["landmarks_visible"][sel], body_map(env)))

        run_expert_episode(env, seed, MAX_STEPS, keep)
        img0, px0, _, _ = frames[0]
        ann = Annotation(points=px0.tolist(), labels=NAMES, image_size=list(img0.shape[:2]), object_ids=[0, 0, 0, 1, 2])
        tracker = ClassicalTracker(ann, ClassicalTrackerOptions(**json.loads(a.tracker_options)))
        tracker.init(img0, px0)
        for img, px, vis, body in frames[1:]:
            p, _ = tracker.track(img)
            for finger, (j, b) in enumerate(zip((3, 4), env._tip_bodies, strict=True)):
                if vis[j]:
                    u, v = np.round(px[j]).astype(int)
                    share = (body[max(v - 2, 0) : v + 3, max(u - 2, 0) : u + 3] == b).mean()
                    rows.append((finger, share, float(np.linalg.norm(p[j] - px[j]))))
    env.close()
    r = np.array(rows)
    print("| finger | share of the 5x5 window on the finger | visible frames | median error px | within 5 px |")
    print("|---|---|---|---|---|")
    for finger, name in ((0, "left"), (1, "right")):
        for lo, hi in BINS:
            s = r[(r[:, 0] == finger) & (r[:, 1] >= lo) & (r[:, 1] < hi)]
            if len(s):
                err, span = s[:, 2], f"{lo:.1f}-{min(hi, 1.0):.1f}"
                print(f"| {name} | {span} | {len(s)} | {np.median(err):.2f} | {(err <= 5).mean():.3f} |")


if __name__ == "__main__":
    main()
