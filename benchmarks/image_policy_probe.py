"""Why an image baseline fails the lift: (1) its plans on the training frames around the expert's
lift, against the expert's; (2) one closed-loop episode, state and action every 10 steps.

    MUJOCO_GL=egl .venv/bin/python benchmarks/image_policy_probe.py \
        --policy benchmarks/out/baselines/train_diffusion/checkpoints/last/pretrained_model \
        --dataset benchmarks/out/baselines/xarm_lift_96_rgb --episodes 6 --seeds 1000

Works for LeRobot's Diffusion Policy (two observation frames) on the 96 px image-only lift data of
benchmarks/image_baselines.sh.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # the closed-loop part renders the sim

import argparse
from pathlib import Path

import numpy as np
import torch

import lerobot_policy_p3po  # noqa: F401  (registers the xarm env)
from lerobot_p3po.dataset.columns import read_columns


def lift_start(action: np.ndarray) -> tuple[int, int]:
    """(first closing frame, first lifting frame) of one expert episode's (T, 4) actions."""
    closed = int(np.where(action[:, 3] > 0)[0][0])
    return closed, closed + int(np.where(action[closed:, 2] > 0.5)[0][0])


def offline(policy, pre, post, root: Path, episodes: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

    dt = 1 / LeRobotDatasetMetadata("local/probe", root=root).fps
    obs_dt = [-dt * k for k in reversed(range(policy.config.n_obs_steps))]
    ds = LeRobotDataset("local/probe", root=root, delta_timestamps={"observation.image": obs_dt,
                                                                     "observation.state": obs_dt})
    table = read_columns(root, ["action", "episode_index", "frame_index", "index"])
    for ep in range(episodes):
        rows = np.flatnonzero(table["episode_index"] == ep)
        rows = rows[np.argsort(table["frame_index"][rows])]
        action = table["action"][rows]
        _, lift = lift_start(action)
        row = []
        for t in (lift - 10, lift - 4, lift, lift + 4):
            item = ds[int(table["index"][rows[t]])]
            b = pre({"observation.image": item["observation.image"][None],
                     "observation.state": item["observation.state"][None], "task": [""]})
            b["observation.images"] = torch.stack([b[k] for k in policy.config.image_features], dim=-4)
            with torch.inference_mode():
                plan = post(policy.diffusion.generate_actions(b))[0]
            n = plan.shape[0]
            row.append(f"lift{t - lift:+d}: plan dz {plan[:, 2].mean():+.2f} (expert {action[t:t + n, 2].mean():+.2f})")
        print(f"episode {ep}: " + " | ".join(row), flush=True)


def closed_loop(policy, pre, post, seeds: list[int], size: int) -> None:
    from lerobot.envs.utils import preprocess_observation

    from lerobot_p3po.sims.xarm import XarmLiftEnv

    env = XarmLiftEnv(observation_height=size, observation_width=size, render_depth=False)
    np.set_printoptions(precision=3, suppress=True)
    for seed in seeds:
        policy.reset()
        torch.manual_seed(seed)
        obs, _ = env.reset(seed=seed)
        for t in range(250):
            o = preprocess_observation({k: v[None] for k, v in obs.items() if k in ("pixels", "agent_pos")})
            with torch.inference_mode():
                a = post(policy.select_action(pre({**o, "task": [""]})))[0].numpy()
            if t % 10 == 0:
                print(f"seed {seed} step {t}: state {obs['agent_pos']} action {a}", flush=True)
            obs, _, terminated, truncated, info = env.step(a)
            if terminated or truncated or info.get("is_success"):
                break
        print(f"seed {seed}: success {bool(info.get('is_success'))} after {t + 1} steps", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True)
    ap.add_argument("--dataset", type=Path, default=Path("benchmarks/out/baselines/xarm_lift_96_rgb"))
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seeds", default="1000")
    ap.add_argument("--size", type=int, default=96)
    args = ap.parse_args()
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.set_num_threads(1)
    policy = DiffusionPolicy.from_pretrained(args.policy).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=args.policy,
                                         preprocessor_overrides={"device_processor": {"device": "cpu"}})
    if args.episodes:
        offline(policy, pre, post, args.dataset, args.episodes)
    if args.seeds:
        closed_loop(policy, pre, post, [int(s) for s in args.seeds.split(",")], args.size)


if __name__ == "__main__":
    main()
