"""The MetaWorld table and plot of benchmarks/metaworld.sh: success per task and method (k/n with a
95% Wilson interval) and the keypoint score of each task's propagated training set.

    .venv/bin/python benchmarks/metaworld_table.py --out benchmarks/out/mw [--tasks "pick-place-v3 ..."]

Cells come from a committed record (`--record`, benchmarks/records/metaworld.json: k, n and the date
of each cell measured so far) with the evaluation folders under --out laid over it and written back:
a machine holding some tasks' folders only still tables and plots every measured cell.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
from pathlib import Path

METHODS = {"p3po_3d": "P3-PO 3D (metaworld_rgbd)", "p3po_2d": "P3-PO 2D (stock metaworld)",
           "p3po_2d_defaults": "P3-PO 2D, policy defaults: + hand xyz (stock metaworld)",
           "p3po_2d_state": "P3-PO 2D + state (stock metaworld)",
           "oracle": "ground-truth oracle (3D)", "act": "ACT (images)"}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return 0.0, 1.0
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, c - h), min(1.0, c + h)


def cell(d: Path) -> tuple[int, int] | None:
    f = d / "eval_info.json"
    if not f.exists():
        return None
    info = json.loads(f.read_text())
    if "per_episode" in info:
        wins = [bool(e["success"]) for e in info["per_episode"]]
    else:  # LeRobot's layout for suite envs (metaworld): per task, its episodes' successes
        wins = [bool(x) for t in info["per_task"] for x in t["metrics"]["successes"]]
    return sum(wins), len(wins)


def measured(d: Path) -> dict | None:
    """A record entry for the evaluation folder d: k, n and the date its eval_info.json was written."""
    if (r := cell(d)) is None:
        return None
    date = datetime.date.fromtimestamp((d / "eval_info.json").stat().st_mtime).isoformat()
    return {"k": r[0], "n": r[1], "measured": date}


def merge_record(record: Path, found: dict) -> dict:
    """The record's nested cells (group -> ... -> method -> entry) with `found` laid over them; written
    back when something changed."""
    cells = json.loads(record.read_text()) if record.exists() else {}
    before = json.dumps(cells, sort_keys=True)

    def lay(dst: dict, src: dict) -> None:
        for key, v in src.items():
            if "k" in v:
                dst[key] = v
            else:
                lay(dst.setdefault(key, {}), v)

    lay(cells, found)
    if json.dumps(cells, sort_keys=True) != before:
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps(cells, indent=1) + "\n")
    return cells


def plot_success(groups: list[str], methods: dict[str, str], cells: dict, figure: Path,
                 per_group: float = 1.4, fontsize: int = 8) -> None:
    """Grouped bars of success (k/n in `cells[(group, method)]`, None: not run) with 95% Wilson
    intervals as error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + per_group * len(groups), 3.2))
    width = 0.8 / len(methods)
    for j, m in enumerate(methods):
        xs, ys, err = [], [], [[], []]
        for i, g in enumerate(groups):
            if cells.get((g, m)) is None:
                continue
            k, n = cells[(g, m)]
            lo, hi = wilson(k, n)
            xs.append(i + (j - (len(methods) - 1) / 2) * width)
            ys.append(k / n)
            err[0].append(k / n - lo)
            err[1].append(hi - k / n)
        if xs:
            ax.bar(xs, ys, width, yerr=err, capsize=2, label=methods[m])
    ax.set_xticks(range(len(groups)), groups, fontsize=fontsize)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (95% Wilson)")
    # above the axes (inside, it hides the bars of the last groups), at most 3 a row: one row of many
    # long labels is wider than the axes and shrinks them in the saved figure
    ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=min(3, len(methods)), frameon=False)
    fig.tight_layout()
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=120, bbox_inches="tight")
    print(f"\nwrote {figure}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/mw"))
    ap.add_argument("--tasks", default="", help="the tasks to table (default: every task of the record and --out)")
    ap.add_argument("--record", type=Path, default=Path("benchmarks/records/metaworld.json"))
    ap.add_argument("--figure", type=Path, default=Path("benchmarks/figures/metaworld_success.png"))
    args = ap.parse_args()
    on_disk = sorted(p.name for p in args.out.iterdir() if p.is_dir()) if args.out.is_dir() else []
    found = {t: {m: e for m in METHODS if (e := measured(args.out / t / f"eval_{m}"))} for t in on_disk}
    record = merge_record(args.record, {t: ms for t, ms in found.items() if ms})
    tasks = args.tasks.split() or list(dict.fromkeys([*record, *on_disk]))
    rows = {t: {m: (e["k"], e["n"]) if (e := record.get(t, {}).get(m)) else None for m in METHODS} for t in tasks}
    print("| task | " + " | ".join(METHODS.values()) + " |")
    print("|---" * (len(METHODS) + 1) + "|")
    for t, r in rows.items():
        cells = []
        for m in METHODS:
            if r[m] is None:
                cells.append("-")
            else:
                k, n = r[m]
                lo, hi = wilson(k, n)
                cells.append(f"{k}/{n} ({100 * k / n:.0f}%, {100 * lo:.0f}-{100 * hi:.0f}; {record[t][m]['measured']})")
        print(f"| {t} | " + " | ".join(cells) + " |")
    print("\nkeypoints (visible frames, score-keypoints on the 30 training episodes):")
    for t in tasks:
        for variant in ("rgbd", "stock"):
            f = args.out / t / f"score_{variant}.json"
            if f.exists():
                o = json.loads(f.read_text())["overall"]
                print(f"  {t} {variant}: median {o['median_px']:.2f} px, within 8 px "
                      f"{o['within8']:.3f}, within 5 px {o['within5']:.3f}, "
                      f"delta_avg {o['delta_avg']:.3f}, occlusion accuracy {o['oa']:.3f}")
    done = [(t, m) for t in tasks for m in METHODS if rows[t][m] is not None]
    if not done:
        return
    name = {t: t.removesuffix("-v3").replace("-topdown", "\ntopdown") for t in tasks}  # labels that fit
    plot_success([name[t] for t in tasks], METHODS, {(name[t], m): rows[t][m] for t in tasks for m in METHODS},
                 args.figure)


if __name__ == "__main__":
    main()
