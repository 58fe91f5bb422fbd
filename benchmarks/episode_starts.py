"""Where episodes start: the gripper's offset from the object at reset (`eef - object_pos`, cm) for the
training seeds and the evaluation seeds of an xArm task, and which evaluation starts fall outside the
box the training starts span. A policy that fails one evaluation seed on every training seed may be
extrapolating, not misreading its points; this tells which, from env resets only (seconds).

    python benchmarks/episode_starts.py --train 0-29 --eval 1000-1029 [--task XarmLift-v0] [--env_kwargs JSON]
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import lerobot_p3po.sims.xarm as xarm


def seeds(spec: str) -> list[int]:
    first, last = (int(s) for s in spec.split("-"))
    return list(range(first, last + 1))


def starts(task: str, env_kwargs: dict, seed_list: list[int]) -> np.ndarray:
    env = gym.make(f"{xarm.GYM_NAMESPACE}/{task}", **env_kwargs).unwrapped
    try:
        out = []
        for s in seed_list:
            env.reset(seed=s)
            out.append((env.eef - env.object_pos) * 100)
        return np.array(out)
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", default="0-29", help="training seeds, first-last")
    ap.add_argument("--eval", default="1000-1029", help="evaluation seeds, first-last")
    ap.add_argument("--task", default="XarmLift-v0")
    ap.add_argument("--env_kwargs", default="{}", help="the env's keyword arguments, JSON")
    a = ap.parse_args(argv)
    kw = json.loads(a.env_kwargs)
    train, test = seeds(a.train), seeds(a.eval)
    tr, ev = starts(a.task, kw, train), starts(a.task, kw, test)
    lo, hi = tr.min(0), tr.max(0)
    print("training starts, eef - object (cm): " + ", ".join(
        f"{ax} {lo[i]:+.1f}..{hi[i]:+.1f}" for i, ax in enumerate("xyz")))
    dist = np.linalg.norm(tr[None, :, :2] - ev[:, None, :2], axis=-1)  # eval x train, in the table's plane
    for s, p, d in zip(test, ev, dist, strict=True):
        out = [f"{ax} {p[i]:+.1f} ({'below' if p[i] < lo[i] else 'above'} by {max(lo[i] - p[i], p[i] - hi[i]):.1f})"
               for i, ax in enumerate("xyz") if not lo[i] <= p[i] <= hi[i]]
        if out:
            j = int(d.argmin())
            print(f"seed {s}: start ({p[0]:+.1f}, {p[1]:+.1f}, {p[2]:+.1f}) cm outside the training box: "
                  f"{'; '.join(out)}; nearest training start seed {train[j]}, {d[j]:.1f} cm away in the plane")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
