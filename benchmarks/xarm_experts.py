"""The xArm sim's scripted experts on every shape, turned up to +-90 degrees (issue 13's target:
>= 95% of seeds on every shape), for the lift and the place task.

    MUJOCO_GL=egl python benchmarks/xarm_experts.py [--seeds 30] [--json benchmarks/out/xarm_experts.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_p3po.sims.xarm.env import XarmLiftEnv  # noqa: E402
from lerobot_p3po.sims.xarm.expert import run_expert_episode  # noqa: E402
from lerobot_p3po.sims.xarm.objects import SHAPES  # noqa: E402
from lerobot_p3po.sims.xarm.place import XarmPlaceEnv  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--seed0", type=int, default=70000)
    ap.add_argument("--json", default="benchmarks/out/xarm_experts.json")
    a = ap.parse_args(argv)
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "seeds": a.seeds, "cells": {}}
    tasks = (("lift", XarmLiftEnv, 250, {}), ("place", XarmPlaceEnv, 400, {"num_distractors": 2}))
    for task, cls, steps, extra in tasks:
        for shape in SHAPES:
            env = cls(object=shape, object_yaw_range=90, control_yaw=True, render_depth=False, **extra)
            t0, ok, failed = time.time(), 0, []
            for seed in range(a.seed0, a.seed0 + a.seeds):
                success, _ = run_expert_episode(env, seed, steps)
                ok += success
                if not success:
                    failed.append(seed)
            env.close()
            out["cells"][f"{task}/{shape}"] = {"success": ok, "n": a.seeds, "failed_seeds": failed,
                                               "s_per_episode": (time.time() - t0) / a.seeds}
            print(f"{task} {shape}: {ok}/{a.seeds} (failed seeds {failed}) "
                  f"{(time.time() - t0) / a.seeds:.1f} s/episode", flush=True)
    with open(a.json, "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
