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
from metaworld_table import cell, wilson  # noqa: E402

METHODS = {"p3po": "P3-PO 3D", "oracle": "ground-truth oracle", "act": "ACT (images)"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/axes"))
    ap.add_argument("--figure", type=Path, default=Path("benchmarks/figures/xarm_axes_success.png"))
    args = ap.parse_args()
    bars = []
    for task in ("lift", "place"):
        d = args.out / task
        if not d.is_dir():
            continue
        conds = sorted({p.name.split("_", 2)[2] for p in d.glob("eval_*_*") if p.is_dir()})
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
                bars.append((f"{task}\\n{c}", m, k / n, lo, hi))
            print(f"| {c} | " + " | ".join(cells) + " |")
        if (d / "score.json").exists():
            o = json.loads((d / "score.json").read_text())["overall"]
            print(f"keypoints ({task} training set): median {o['median_px']:.2f} px, within 5 px {o['within5']:.3f}, "
                  f"delta_avg {o['delta_avg']:.3f}, occlusion accuracy {o['oa']:.3f}")
    if not bars:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(dict.fromkeys(b[0] for b in bars))
    fig, ax = plt.subplots(figsize=(1.5 + 1.1 * len(labels), 3.2))
    width = 0.8 / len(METHODS)
    for j, m in enumerate(METHODS):
        pts = [(labels.index(lbl), v, lo, hi) for lbl, mm, v, lo, hi in bars if mm == m]
        if pts:
            xs = [i + (j - (len(METHODS) - 1) / 2) * width for i, *_ in pts]
            ax.bar(xs, [p[1] for p in pts], width, yerr=[[p[1] - p[2] for p in pts], [p[3] - p[1] for p in pts]],
                   capsize=2, label=METHODS[m])
    ax.set_xticks(range(len(labels)), [lbl.replace("\\n", "\n") for lbl in labels], fontsize=6)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (95% Wilson)")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=120)
    print(f"\nwrote {args.figure}")


if __name__ == "__main__":
    main()
