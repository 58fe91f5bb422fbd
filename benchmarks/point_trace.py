"""Frame-by-frame trace of one annotated point as a trained P3-PO policy sees it online in the sim:
its pixel error, its visibility (the sim's / the pipeline's), the depth it was lifted at against the
truth and against what its own pixel shows, and the policy's action. Where a keypoint goes wrong
while the hand works (a finger over the object, the wrist turning), this says which stage moved it.

    MUJOCO_GL=egl .venv/bin/python benchmarks/point_trace.py --policy CKPT --point object_top_center \
        [--task XarmPlace-v0] [--env '{"object": "cylinder"}'] [--seed 2003] [--frames 60:120]

One line per frame of --frames (start:stop); the rollout runs to stop (or the episode's end).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # this script renders the sim: headless GL, before MuJoCo loads

import argparse
import json

import numpy as np
import torch
from lerobot.envs.utils import preprocess_observation

import lerobot_policy_p3po  # noqa: F401  (registers p3po and xarm)
from lerobot_p3po.sims.rollout import load_policy, record_keypoints
from lerobot_p3po.sims.xarm import XarmLiftEnv
from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

TASKS = {"XarmLift-v0": XarmLiftEnv, "XarmPlace-v0": XarmPlaceEnv}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a P3-PO checkpoint (pretrained_model directory)")
    p.add_argument("--point", required=True, help="an annotated point's landmark name, e.g. object_top_center")
    p.add_argument("--task", default="XarmPlace-v0", choices=sorted(TASKS))
    p.add_argument("--env", default="{}", help="env keyword arguments (JSON), e.g. '{\"object\": \"cylinder\"}'")
    p.add_argument("--seed", type=int, default=2003)
    p.add_argument("--frames", default="60:120")
    a = p.parse_args()
    start, stop = (int(x) for x in a.frames.split(":"))

    policy, pre, post = load_policy(a.policy)
    env = TASKS[a.task](**json.loads(a.env))
    source = policy.keypoint_source()
    if len(source.cameras) != 1:
        raise SystemExit(f"point_trace follows one camera; this policy reads {source.cameras}")
    if source.settings.frame != "camera" or source.settings.depth == "none":
        raise SystemExit("point_trace compares depths in the camera frame: this policy's keypoints are not")
    landmarks = source.annotation.landmarks or []
    if a.point not in landmarks:
        raise SystemExit(f"--point={a.point} is not annotated: the policy's points are {landmarks}")
    i, j = landmarks.index(a.point), list(env.landmark_names).index(a.point)
    policy.reset()
    recorded = record_keypoints(policy)
    obs, _ = env.reset(seed=a.seed)
    print("frame | px error (u, v) | visible sim/ours | depth m: ours / true / own pixel | action")
    for t in range(stop):
        batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}), "task": [env.task_description]})
        with torch.inference_mode():
            action = post(policy.select_action(batch))[0].numpy()
        if t >= start:
            f = recorded.last
            truth_px = obs["landmarks_px"].reshape(-1, 2)[j]
            truth_z = obs["landmarks_3d"].reshape(-1, 3)[j, 2]
            depth = obs["depth"][..., 0]
            u, v = np.clip(np.round(f.points_2d[i]).astype(int), 0, np.array(depth.shape[::-1]) - 1)
            print(f"{t} | {np.round(f.points_2d[i] - truth_px, 1)} | {int(obs['landmarks_visible'][j])}/"
                  f"{int(f.visible[i])} | {f.points_3d[i][2]:.3f} / {truth_z:.3f} / {depth[v, u]:.3f} | "
                  f"{np.round(action, 2)}")
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break


if __name__ == "__main__":
    main()
