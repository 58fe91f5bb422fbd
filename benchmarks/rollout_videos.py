"""Overlay videos of a trained P3-PO policy in the sim: one success and one failure, with the points
the policy saw (tracked online, a colour per point, hollow when flagged hidden) and the sim's
ground-truth landmarks as crosses. The same loop as lerobot-eval (its processors, select_action).

    MUJOCO_GL=egl .venv/bin/python benchmarks/rollout_videos.py --policy CKPT [--seed 1000] \
        [--tries 10] [--env '{"num_distractors": 2}'] [--task XarmPlace-v0] [--out benchmarks/figures]
        [--seeds 2002,2011]

Writes <out>/<name>_success.mp4, <name>_failure.mp4 and a contact sheet <name>_rollouts.png
(6 frames of each), from the first success and the first failure among seeds seed .. seed+tries-1;
with --seeds, <name>_seed<S>.mp4 for each of those seeds instead. Every episode prints its trace:
per point, the error against the ground truth on the frames where the landmark is visible (median,
max) and the first frame beyond 5 px, i.e. where an episode loses a point.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # this script renders the sim: headless GL, before MuJoCo loads

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

import lerobot_policy_p3po  # noqa: F401  (registers p3po and xarm)
from lerobot_p3po.sims.rollout import load_policy, rollout
from lerobot_p3po.sims.xarm import XarmLiftEnv
from lerobot_p3po.sims.xarm.place import XarmPlaceEnv
from lerobot_p3po.visualize import write_mp4

TASKS = {"XarmLift-v0": (XarmLiftEnv, 250), "XarmPlace-v0": (XarmPlaceEnv, 400)}  # env class, episode steps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a P3-PO checkpoint (pretrained_model directory)")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--tries", type=int, default=10)
    p.add_argument("--env", default="{}", help="the env's arguments as JSON, e.g. '{\"num_distractors\": 2}'")
    p.add_argument("--task", default="XarmLift-v0", choices=sorted(TASKS))
    p.add_argument("--seeds", help="comma-separated seeds to play and film, instead of --seed/--tries")
    p.add_argument("--name", default="p3po")
    p.add_argument("--out", default="benchmarks/figures")
    a = p.parse_args()
    policy, pre, post = load_policy(a.policy)
    env_cls, steps = TASKS[a.task]
    env = env_cls(**json.loads(a.env))
    seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else range(a.seed, a.seed + a.tries)
    found: dict[str, tuple[int, list]] = {}
    for seed in seeds:
        trace: list = []
        ok, _, frames = rollout(policy, pre, post, env, seed, max_steps=steps, trace=trace)
        kind = "success" if ok else "failure"
        print(f"seed {seed}: {kind} after {len(frames)} steps", flush=True)
        print_trace(trace, policy)
        found.setdefault(f"seed{seed}" if a.seeds else kind, (seed, frames))
        if len(found) == 2 and not a.seeds:
            break
    env.close()
    out = Path(a.out)
    rows = []
    for kind, (seed, frames) in sorted(found.items(), reverse=True):
        path = out / f"{a.name}_{kind}.mp4"
        write_mp4(frames, path, fps=15)
        print(f"wrote {path} (seed {seed}, {len(frames)} frames)")
        pick = np.linspace(0, len(frames) - 1, 6).astype(int)
        row = np.concatenate([cv2.resize(frames[i], (224, 224), interpolation=cv2.INTER_AREA) for i in pick], 1)
        cv2.putText(row, f"{kind} (seed {seed})", (6, 216), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1)
        rows.append(row)
    sheet = out / f"{a.name}_rollouts.png"
    cv2.imwrite(str(sheet), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))
    print(f"wrote {sheet}")


def print_trace(trace: list, policy) -> None:
    """Per point: error (px) against the ground truth on its visible frames, and where it first
    exceeds 5 px (the frame, and the point's own flag there)."""
    if not trace:
        return
    ann = policy.keypoint_source().annotation
    labels = [ann.labels[i] for i in ann.indices_of(ann.camera_names[0])]
    pts, flags, gt, gt_vis = (np.stack(x) for x in zip(*trace, strict=True))
    err = np.linalg.norm(pts - gt, axis=-1)  # (frames, points)
    for j, label in enumerate(labels):
        e = np.where(gt_vis[:, j], err[:, j], np.nan)
        far = np.flatnonzero(e > 5)
        flag = "visible" if len(far) and flags[far[0], j] else "hidden"
        first = f"first > 5 px at frame {far[0]} (flagged {flag})" if len(far) else ""
        print(f"  {label:>24}: median {np.nanmedian(e):5.2f} px, max {np.nanmax(e):6.2f}, "
              f"{len(far):3d} of {int(gt_vis[:, j].sum())} visible frames > 5 px {first}")


if __name__ == "__main__":
    main()
