"""Training data path of p3po: `lerobot-train` on the default `propagate` output (videos kept) and on
the points-only copy, with LeRobot's default --num_workers and with 0 (the target: the default
output within 10% of the points-only speed, with no flag).

    .venv/bin/python benchmarks/data_speed.py --full benchmarks/out/xarm_lift_kp_full \
        --points benchmarks/out/xarm_lift_kp [--steps 200]

Reads lerobot-train's own per-step logs (data_s: waiting for the batch, updt_s: the update) and
prints their medians over the logged intervals after the first (warm-up).
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent


def train(root: Path, steps: int, workers: int | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(BIN / "lerobot-train"), "--policy.type=p3po", f"--dataset.repo_id=local/{root.name}",
               f"--dataset.root={root}", "--policy.device=cpu", "--policy.push_to_hub=false",
               "--wandb.enable=false", f"--steps={steps}", f"--save_freq={steps}", "--log_freq=20",
               "--batch_size=64", f"--output_dir={tmp}/out"]
        if workers is not None:
            cmd.append(f"--num_workers={workers}")
        t = time.time()
        r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        wall = time.time() - t
    if r.returncode != 0:
        sys.exit(r.stderr[-3000:])
    log = r.stdout + r.stderr
    data = [float(x) for x in re.findall(r"data_s:([0-9.]+)", log)][1:]
    updt = [float(x) for x in re.findall(r"updt_s:([0-9.]+)", log)][1:]
    return {"data_s": statistics.median(data), "updt_s": statistics.median(updt), "wall_s": wall}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--full", type=Path, required=True, help="propagate's default output (videos kept)")
    p.add_argument("--points", type=Path, required=True, help="the --output.points_only=true output")
    p.add_argument("--steps", type=int, default=200)
    a = p.parse_args()
    for name, root in (("points-only", a.points), ("default (videos)", a.full)):
        for workers in (None, 0):
            r = train(root.resolve(), a.steps, workers)
            w = "LeRobot's default" if workers is None else str(workers)
            print(f"{name:17s} num_workers={w:17s} data_s {r['data_s']:.3f}  updt_s {r['updt_s']:.3f}  "
                  f"{a.steps} steps in {r['wall_s']:.0f} s", flush=True)


if __name__ == "__main__":
    main()
