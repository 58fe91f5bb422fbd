"""Success table (paper Tables I-III in the xArm sim): every method x condition through lerobot-eval.

    .venv/bin/python benchmarks/success_table.py --methods p3po=CKPT act=CKPT ... \
        [--conditions in_domain,new_colour_a,...] [--n_episodes 30] [--out benchmarks/out/success]

Each cell runs the real `lerobot-eval` on fixed seeds (1000, 1001, ... : disjoint from the
training seeds 0..~40) and is cached in <out>/cells/<method>__<condition>/eval_info.json, so an
interrupted run resumes. At the end it writes <out>/success.json, <out>/success.md (k/n, % and
the 95% Wilson interval) and <out>/success.png (bars with those intervals).

A method spec is NAME=CHECKPOINT[::extra lerobot-eval flags separated by spaces], e.g.
`p3po_oracle=CKPT::--policy.keypoints_source=landmarks`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from metaworld_table import plot_success, wilson  # noqa: E402  (the interval and plot of every table)

BIN = Path(sys.executable).parent
EVAL_SEED = 1000
# The training distribution is the scene's default (teal cube of half size 3.5 cm, +-5 cm spawn).
CONDITIONS: dict[str, list[str]] = {
    "in_domain": [],
    "spatial_x2": ["--env.cube_xy_range=0.10"],
    "new_colour_orange": ["--env.cube_rgba=[0.9,0.5,0.1,1]"],
    "new_colour_purple": ["--env.cube_rgba=[0.55,0.25,0.8,1]"],
    "new_size_small": ["--env.cube_half_size=0.025"],
    "distractors_2": ["--env.num_distractors=2"],
    "distractors_4": ["--env.num_distractors=4"],
}
ROWS = {  # how the paper groups them
    "in_domain": "in-domain",
    "spatial_x2": "spatial (spawn range x2)",
    "new_colour_orange": "new object: orange cube",
    "new_colour_purple": "new object: purple cube",
    "new_size_small": "new object: smaller cube (5 cm, not 7)",
    "distractors_2": "2 distractors",
    "distractors_4": "4 distractors",
}


def run_cell(name: str, ckpt: str, extra: list[str], cond: str, n: int, out: Path, env: dict) -> dict:
    cell = out / "cells" / f"{name}__{cond}"
    info_path = cell / "eval_info.json"
    if info_path.exists():
        return json.loads(info_path.read_text())
    cmd = [str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=xarm", *CONDITIONS[cond], *extra,
           f"--eval.n_episodes={n}", "--eval.batch_size=1", "--policy.device=cpu", f"--seed={EVAL_SEED}",
           f"--output_dir={cell}"]
    print(f"[success] {name} / {cond}: {' '.join(cmd)}", flush=True)
    t = time.time()
    log = cell.with_suffix(".log")
    cell.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if r.returncode != 0:
        raise SystemExit(f"[success] {name} / {cond} failed: see {log}")
    info = json.loads(info_path.read_text())
    o = info["overall"]
    print(f"[success] {name} / {cond}: {o['pc_success']:.1f}% of {o['n_episodes']} in {time.time() - t:.0f} s",
          flush=True)
    return info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", required=True)
    p.add_argument("--conditions", default=",".join(CONDITIONS))
    p.add_argument("--n_episodes", type=int, default=30)
    p.add_argument("--out", default="benchmarks/out/success")
    p.add_argument("--jobs", type=int, default=1,
                   help="cells evaluated at once (each lerobot-eval uses one core: at most the core count)")
    a = p.parse_args()
    out = Path(a.out)
    conds = a.conditions.split(",")
    unknown = set(conds) - set(CONDITIONS)
    if unknown:
        raise SystemExit(f"unknown conditions {sorted(unknown)}: use {', '.join(CONDITIONS)}")
    cells = []
    for spec in a.methods:
        name, rest = spec.split("=", 1)
        ckpt, _, extra = rest.partition("::")
        cells += [(name, ckpt, extra.split(), cond) for cond in conds]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    if a.jobs > 1:  # a core each: OpenMP threads of two processes sharing a core wait on each other
        env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // a.jobs))
    with ThreadPoolExecutor(max_workers=a.jobs) as pool:  # threads only wait on lerobot-eval processes
        infos = list(pool.map(lambda c: run_cell(*c, a.n_episodes, out, env), cells))
    table: dict[str, dict[str, list[int]]] = {}
    for (name, _, _, cond), info in zip(cells, infos, strict=True):
        n = int(info["overall"]["n_episodes"])
        table.setdefault(name, {})[cond] = [round(info["overall"]["pc_success"] * n / 100), n]
    # Merge with cells of earlier invocations so one table holds every method run so far.
    res_path = out / "success.json"
    merged = json.loads(res_path.read_text()) if res_path.exists() else {}
    for m, cells in table.items():
        merged.setdefault(m, {}).update(cells)
    res_path.write_text(json.dumps(merged, indent=2) + "\n")
    write_markdown(merged, out / "success.md")
    plot(merged, out / "success.png")
    print((out / "success.md").read_text())


def write_markdown(table: dict, path: Path) -> None:
    methods = list(table)
    lines = ["| condition | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for cond, label in ROWS.items():
        if not any(cond in table[m] for m in methods):
            continue
        cells = []
        for m in methods:
            if cond in table[m]:
                k, n = table[m][cond]
                lo, hi = wilson(k, n)
                cells.append(f"{k}/{n} ({100 * k / n:.0f}%, {100 * lo:.0f}-{100 * hi:.0f})")
            else:
                cells.append("-")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def plot(table: dict, path: Path) -> None:
    """Grouped bars per condition with 95% Wilson intervals."""
    conds = [c for c in ROWS if any(c in table[m] for m in table)]
    cells = {(ROWS[c].replace(": ", ":\n"), m): tuple(table[m][c]) for m in table for c in conds if c in table[m]}
    plot_success([ROWS[c].replace(": ", ":\n") for c in conds], {m: m for m in table}, cells, path, fontsize=6)


if __name__ == "__main__":
    main()
