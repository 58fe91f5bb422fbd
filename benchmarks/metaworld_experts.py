"""MetaWorld's own scripted experts on LeRobot's MetaWorld env (the recorder's demonstrators), and
what rendering costs: the facts a MetaWorld benchmark budget is planned from.

    .venv/bin/python benchmarks/metaworld_experts.py [--seeds 5] [--tasks pick-place-v3,...] \
        [--json benchmarks/out/metaworld_experts.json]

For each MT50 task LeRobot knows (TASK_POLICY_MAPPING), the expert acts on the raw MetaWorld
observation of LeRobot's own wrapper (object positions follow the seed, as in lerobot-eval) for at
most 500 steps, without rendering; success is MetaWorld's `info["success"]`. Then one task is
rendered from LeRobot's camera (corner2, moved as LeRobot does) at 480 and 224 px.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")  # this script owns its process and renders


def expert_episode(task: str, seed: int, max_steps: int = 500) -> tuple[bool, int]:
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING, MetaworldEnv

    wrapper = MetaworldEnv(task=task)
    wrapper.reset(seed=seed)  # builds the env as LeRobot does
    env, expert = wrapper._env, TASK_POLICY_MAPPING[task]()
    raw, _ = env.reset(seed=seed)
    for t in range(max_steps):
        raw, _, _, _, info = env.step(np.clip(expert.get_action(raw), -1, 1))
        if info.get("success"):
            return True, t + 1
    return False, max_steps


def render_ms(task: str, size: int, frames: int = 20) -> float:
    """One step plus a render of LeRobot's camera at size x size. LeRobot 0.6.1's wrapper renders at
    MetaWorld's default 480 px whatever its observation_width/height say, so the env is built as the
    wrapper builds it, with the renderer's size given."""
    import metaworld

    mt1 = metaworld.MT1(task, seed=42)
    env = mt1.train_classes[task](render_mode="rgb_array", camera_name="corner2", width=size, height=size)
    env.set_task(mt1.train_tasks[0])
    env.model.cam_pos[2] = [0.75, 0.075, 0.7]  # LeRobot's camera placement
    env.reset(seed=0)
    times = []
    for _ in range(frames):
        t = time.perf_counter()
        env.step(np.zeros(4, np.float32))
        image = env.render()
        times.append(1e3 * (time.perf_counter() - t))
    assert image.shape[:2] == (size, size), image.shape
    env.close()
    return statistics.median(times)


def main() -> None:
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--tasks", default=None, help="comma-separated MetaWorld task names (default: all)")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    tasks = a.tasks.split(",") if a.tasks else sorted(TASK_POLICY_MAPPING)
    results = {}
    for task in tasks:
        runs = [expert_episode(task, s) for s in range(a.seeds)]
        ok = [n for s, n in runs if s]
        results[task] = {"success": len(ok), "n": len(runs), "median_steps": statistics.median(ok) if ok else None}
        print(f"{task:32s} {len(ok)}/{len(runs)}  median steps {results[task]['median_steps']}", flush=True)
    solved = sum(r["success"] == r["n"] for r in results.values())
    print(f"experts solving every seed: {solved}/{len(results)} tasks")
    timing = {size: render_ms("pick-place-v3", size) for size in (480, 224)}
    print(f"step + render, pick-place-v3: 480 px {timing[480]:.0f} ms, 224 px {timing[224]:.0f} ms (median of 20)")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({"experts": results, "render_ms": timing}, indent=2))


if __name__ == "__main__":
    main()
