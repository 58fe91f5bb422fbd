"""The table and plot of benchmarks/xarm_axes.sh: success per task, condition and method (k/n with a
95% Wilson interval) and each task's keypoint score.

    .venv/bin/python benchmarks/xarm_axes_table.py --out benchmarks/out/axes

The cells come from two places: `--record` (benchmarks/records/xarm_axes.json, committed: every
cell measured so far, k/n and the date of its eval_info.json) and the evaluation folders under
--out, which replace the record's cell and are written back into it. So one machine's folders
never hold every row (a fresh checkout has none), yet the plot always shows every measured row.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from metaworld_table import measured, merge_record, plot_success, wilson  # noqa: E402

METHODS = {"p3po": "P3-PO 3D, points only",
           "p3po_shift": "P3-PO 3D, defaults (+ state, no gripper, scene shift +-3 cm)",
           "p3po_arm": "P3-PO 3D, + state, no gripper (defaults to the 47th)",
           "p3po_state": "P3-PO 3D + whole state", "p3po_noise": "P3-PO 3D, defaults to the 47th + 5 mm keypoint noise",
           "p3po_spread": "P3-PO 3D, defaults to the 47th + object spread x0.5-1.5", "oracle": "ground-truth oracle",
           "act": "ACT (images)"}


def method_and_condition(name: str) -> tuple[str, str] | None:
    """The method and condition of an evaluation folder `eval_<method>_<condition>` (method names hold
    `_` too: the longest matching method wins)."""
    for m in sorted(METHODS, key=len, reverse=True):
        if name.startswith(f"eval_{m}_"):
            return m, name[len(f"eval_{m}_"):]
    return None


def merged_cells(out: Path, record: Path) -> dict:
    """task -> condition -> method -> {k, n, measured}: the record, updated from the folders under out."""
    found: dict = {}
    for task in ("lift", "place"):
        for p in sorted((out / task).glob("eval_*_*")) if (out / task).is_dir() else []:
            mc = method_and_condition(p.name) if p.is_dir() else None
            if mc is None or (e := measured(p)) is None:
                continue
            m, c = mc
            found.setdefault(task, {}).setdefault(c, {})[m] = e
    return merge_record(record, found)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/axes"))
    ap.add_argument("--record", type=Path, default=Path("benchmarks/records/xarm_axes.json"))
    ap.add_argument("--figure", type=Path, default=Path("benchmarks/figures/xarm_axes_success.png"))
    args = ap.parse_args()
    cells = merged_cells(args.out, args.record)
    success = {}
    for task, conds in cells.items():
        print(f"\n{task}\n| condition | " + " | ".join(METHODS.values()) + " |\n" + "|---" * (len(METHODS) + 1) + "|")
        for c, by_method in conds.items():
            row = []
            for m in METHODS:
                if m not in by_method:
                    row.append("-")
                    continue
                k, n = by_method[m]["k"], by_method[m]["n"]
                lo, hi = wilson(k, n)
                row.append(f"{k}/{n} ({100 * k / n:.0f}%, {100 * lo:.0f}-{100 * hi:.0f}; {by_method[m]['measured']})")
                success[(f"{task}\n{c}", m)] = (k, n)
            print(f"| {c} | " + " | ".join(row) + " |")
        score = args.out / task / "score.json"
        if score.exists():
            o = json.loads(score.read_text())["overall"]
            print(f"keypoints ({task} training set): median {o['median_px']:.2f} px, within 5 px {o['within5']:.3f}, "
                  f"delta_avg {o['delta_avg']:.3f}, occlusion accuracy {o['oa']:.3f}")
    if success:
        groups = list(dict.fromkeys(g for g, _ in success))
        plot_success(groups, METHODS, success, args.figure, per_group=1.1, fontsize=6)


if __name__ == "__main__":
    main()
