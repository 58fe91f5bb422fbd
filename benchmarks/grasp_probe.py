"""Where a P3-PO checkpoint closes its gripper on the xArm lift, against the scripted expert's grasp: the
hand's height above the table, its offset from the object and the wrist's yaw error, per seed. The
thirty-ninth session's reading of the capsule's failures (benchmarks/RESULTS.md).

    MUJOCO_GL=egl python benchmarks/grasp_probe.py CHECKPOINT --object capsule --seeds 2000,2001,2002 \
        [--object_yaw_range 45] [--landmarks]

The episode of a seed is the one lerobot-eval plays for it (the same env arguments as the axes lift's
cells: wrist-yaw action, yaw within --object_yaw_range). --landmarks feeds the policy the sim's exact
points instead of the tracked ones (the policy is the same checkpoint).
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot.envs.utils import preprocess_observation  # noqa: E402

from lerobot_p3po.sims.rollout import load_policy  # noqa: E402
from lerobot_p3po.sims.xarm.env import XarmLiftEnv  # noqa: E402
from lerobot_p3po.sims.xarm.expert import grasp_height  # noqa: E402
from lerobot_p3po.sims.xarm.scene import TABLE_TOP_Z  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a P3-PO pretrained_model directory trained with --env.control_yaw=true")
    ap.add_argument("--object", default="capsule")
    ap.add_argument("--object_yaw_range", type=float, default=45.0)
    ap.add_argument("--seeds", default="2000,2001,2002,2003,2004,2005")
    ap.add_argument("--landmarks", action="store_true", help="the sim's exact points instead of tracked ones")
    a = ap.parse_args()
    policy, pre, post = load_policy(a.checkpoint)
    if a.landmarks:  # the keypoint source is made on first use: switching it here feeds the sim's points
        policy.config.keypoints_source = "landmarks"
    env = XarmLiftEnv(object=a.object, object_yaw_range=a.object_yaw_range, control_yaw=True)
    for seed in (int(s) for s in a.seeds.split(",")):
        policy.reset()
        obs, _ = env.reset(seed=seed)
        expert_z = grasp_height(env) - TABLE_TOP_Z
        closed, ok = None, False
        for t in range(250):
            batch = pre({**preprocess_observation({k: v[None] for k, v in obs.items()}),
                         "task": [env.task_description]})
            with torch.inference_mode():
                action = post(policy.select_action(batch))[0].numpy()
            if closed is None and action[3] > 0:  # the first step the policy commands the gripper closed
                closed = (t, env.eef[2] - TABLE_TOP_Z, (env.object_pos[:2] - env.eef[:2]) * 100,
                          np.degrees(env.grasp_yaw - env.wrist_yaw), np.degrees(env.object_yaw))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                ok = bool(info["is_success"])
                break
        if closed is None:
            print(f"seed {seed}: success={ok}, never closed")
            continue
        t, z, dxy, dyaw, yaw = closed
        print(f"seed {seed}: success={ok}, closes at step {t}, {100 * z:.2f} cm above the table (expert "
              f"{100 * expert_z:.2f}), object - hand {np.round(dxy, 2)} cm, wrist {dyaw:+.0f} deg off the "
              f"grasp axis (object yaw {yaw:+.0f})", flush=True)
    env.close()


if __name__ == "__main__":
    main()
