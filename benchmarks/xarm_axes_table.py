"""The table and plot of benchmarks/xarm_axes.sh: success per task, condition and method (k/n with a
95% Wilson interval) and each task's keypoint score.

    .venv/bin/python benchmarks/xarm_axes_table.py --out benchmarks/out/axes
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from metaworld_table import cell, plot_success, wilson  # noqa: E402

METHODS = {"p3po": "P3-PO 3D, points only", "p3po_arm": "P3-PO 3D, defaults (+ state, no gripper)",
           "p3po_state": "P3-PO 3D + whole state", "oracle": "ground-truth oracle", "act": "ACT (images)"}


def condition(name: str) -> str | None:
    """The condition of an evaluation folder `eval_<method>_<condition>` (method names hold `_` too)."""
    for m in sorted(METHODS, key=len, reverse=True):
        if name.startswith(f"eval_{m}_"):
            return name[len(f"eval_{m}_"):]
    return None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/axes"))
    ap.add_argument("--figure", type=Path, default=Path("benchmarks/figures/xarm_axes_success.png"))
    args = ap.parse_args()
    success = {}
    for task in ("lift", "place"):
        d = args.out / task
        if not d.is_dir():
            continue
        conds = sorted({c for p in d.glob("eval_*_*") if p.is_dir() and (c := condition(p.name))})
        print(f"\n{task}\n| condition | " + " | ".join(METHODS.values()) + " |\n" + "|---" * (len(METHODS) + 1) + "|")
        for c in conds:
            cells = []
            for m in METHODS:
                r = cell(d / f"eval_{m}_{c}")
                if r is None:
                    cells.append("-")
                    continue
                k, n = r
                lo, hi = wilson(k, n)
                cells.append(f"{k}/{n} ({100 * k / n:.0f}%, {100 * lo:.0f}-{100 * hi:.0f})")
                success[(f"{task}\n{c}", m)] = r
            print(f"| {c} | " + " | ".join(cells) + " |")
        if (d / "score.json").exists():
            o = json.loads((d / "score.json").read_text())["overall"]
            print(f"keypoints ({task} training set): median {o['median_px']:.2f} px, within 5 px {o['within5']:.3f}, "
                  f"delta_avg {o['delta_avg']:.3f}, occlusion accuracy {o['oa']:.3f}")
    if success:
        groups = list(dict.fromkeys(g for g, _ in success))
        plot_success(groups, METHODS, success, args.figure, per_group=1.1, fontsize=6)


if __name__ == "__main__":
    main()
