"""Success over training seeds (issue 14): per-seed k/n and the mean with a 95% interval.

    .venv/bin/python benchmarks/seeds_table.py --cells benchmarks/out/seeds/cells \
        --methods p3po,act [--out benchmarks/out/seeds]
    .venv/bin/python benchmarks/seeds_table.py --rows axes --record benchmarks/records/seeds_axes_scales.json \
        --figure benchmarks/figures/seeds_axes_scales.png --cells ... --out ...   # the three-size axes lift
    .venv/bin/python benchmarks/seeds_table.py --rows place --record benchmarks/records/seeds_place.json \
        --figure benchmarks/figures/seeds_place.png --title "xArm place" --versus p3po_shift,act \
        --cells ... --out ...   # the place task

Reads the cells of benchmarks/success_table.py named `<method>_s<seed>__<condition>` (one
lerobot-eval per trained seed and condition) and writes seeds.md (a row per condition, a column per
method: `k1/n, k2/n, k3/n -> mean% [lo, hi]`) and seeds.png (bars at the mean, the interval drawn).

The interval is a two-level bootstrap (10 000 resamples): seeds are drawn with replacement, then
episodes within each drawn seed, so it holds both what a training seed changes and the episodes'
own noise; with one seed it is the plain bootstrap over episodes. It needs each seed's k/n only
(which episodes failed does not change a resample's distribution).

`--versus A,B` adds seeds_gap.md: the mean of A minus the mean of B per condition, with the 95% interval
of the difference (each method resampled on its own, the resamples subtracted).

Every cell measured so far is kept in a committed record (`--record`, benchmarks/records/seeds_lift.json:
method -> condition -> seed -> k, n, date); the cells found under --cells replace the record's and are
written back, so the table and `--figure` hold runs no single machine keeps (`p3po_whole_state`: the
policy's defaults of the nineteenth to twenty-third sessions, the whole robot state).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from metaworld_table import measured, merge_record
from success_table import ROWS as LIFT_ROWS

# the conditions of each table: the main lift table's (success_table.py) and the axes lift's (xarm_axes.sh)
AXES_ROWS = {"in_domain": "in-domain", "cylinder": "new shape: cylinder", "prism": "new shape: prism",
             "capsule": "new shape: capsule", "yaw_90": "yaw +-90 (trained +-45)",
             "cylinder_yellow_2_distractors": "yellow cylinder + 2 distractors"}
PLACE_ROWS = {"in_domain": "in-domain", "cylinder": "new object: cylinder",
              "target_blue_large": "new target: blue, radius 8 cm", "distractors_2": "2 distractors"}
TABLES = {"lift": LIFT_ROWS, "axes": AXES_ROWS, "place": PLACE_ROWS}

# legend names of the methods cells are named by (others are shown as named)
LABELS = {"p3po": "P3-PO, defaults (points + state without the gripper)",
          "p3po_whole_state": "P3-PO, points + the whole state (defaults until the 24th session)",
          "p3po_noise": "P3-PO, defaults + 5 mm keypoint noise in training", "act": "ACT (96 px images + state)",
          "p3po_shift": "P3-PO, defaults (points + state without the gripper, the scene shift: the 48th's)",
          "p3po_noshift": "P3-PO, defaults without the scene shift (to the 47th session)"}
CELL = re.compile(r"(?P<method>.+)_s(?P<seed>\d+)__(?P<cond>[a-z0-9_]+)$")


def load(cells: Path, record: Path) -> dict[str, dict[str, dict[int, list[bool]]]]:
    """method -> condition -> seed -> per-episode successes (k ones, n - k zeros), the record's cells
    with those under `cells` laid over them."""
    found: dict = {}
    for f in sorted(cells.glob("*/eval_info.json")) if cells.is_dir() else []:
        m = CELL.match(f.parent.name)
        if m:
            found.setdefault(m["method"], {}).setdefault(m["cond"], {})[m["seed"]] = measured(f.parent)
    merged = merge_record(record, found)
    return {m: {c: {int(s): [True] * e["k"] + [False] * (e["n"] - e["k"]) for s, e in seeds.items()}
                for c, seeds in conds.items()} for m, conds in merged.items()}


def resample(per_seed: list[list[bool]], n_boot: int = 10_000, rng_seed: int = 0) -> tuple[float, np.ndarray]:
    """Mean success over seeds and n_boot two-level bootstrap means: seeds drawn with replacement, then
    episodes within each drawn seed."""
    rng = np.random.default_rng(rng_seed)
    runs = [np.asarray(s, float) for s in per_seed]
    mean = float(np.mean([r.mean() for r in runs]))
    stats = np.empty(n_boot)
    for b in range(n_boot):
        picked = rng.integers(len(runs), size=len(runs))
        stats[b] = np.mean([rng.choice(runs[i], size=len(runs[i])).mean() for i in picked])
    return mean, stats


def bootstrap(per_seed: list[list[bool]], n_boot: int = 10_000, rng_seed: int = 0) -> tuple[float, float, float]:
    """Mean success over seeds and its 95% two-level bootstrap interval (fractions)."""
    mean, stats = resample(per_seed, n_boot, rng_seed)
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return mean, float(lo), float(hi)


def gap(runs_a: list[list[bool]], runs_b: list[list[bool]], n_boot: int = 10_000) -> tuple[float, float, float]:
    """Mean of A minus mean of B (fractions) and its 95% interval: the two methods' trainings are
    independent, so each is resampled on its own (other rng streams) and the resamples subtracted."""
    mean_a, stats_a = resample(runs_a, n_boot, rng_seed=0)
    mean_b, stats_b = resample(runs_b, n_boot, rng_seed=1)
    lo, hi = np.percentile(stats_a - stats_b, [2.5, 97.5])
    return mean_a - mean_b, float(lo), float(hi)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", default="benchmarks/out/seeds/cells")
    p.add_argument("--methods", default="", help="comma-separated; default: every method found")
    p.add_argument("--out", default="benchmarks/out/seeds")
    p.add_argument("--record", default="benchmarks/records/seeds_lift.json")
    p.add_argument("--figure", default="benchmarks/figures/seeds_lift.png")
    p.add_argument("--rows", default="lift", choices=sorted(TABLES), help="whose conditions: the main lift "
                   "table's (success_table.py), the axes lift's or the place task's (xarm_axes.sh)")
    p.add_argument("--title", default="xArm lift")
    p.add_argument("--versus", default="p3po,act",
                   help="A,B: also write A's lead over B per condition, in points, with its 95%% interval")
    a = p.parse_args()
    rows = TABLES[a.rows]
    data = load(Path(a.cells), Path(a.record))
    methods = [m for m in a.methods.split(",") if m] or sorted(data)
    missing = [m for m in methods if m not in data]
    if missing:
        raise SystemExit(f"no cells for {missing} in {a.cells} (cells are named <method>_s<seed>__<condition>)")
    conds = [c for c in rows if any(c in data[m] for m in methods)]
    summary = {m: {} for m in methods}
    lines = ["| condition | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for c in conds:
        row = []
        for m in methods:
            seeds = data[m].get(c)
            if not seeds:
                row.append("-")
                continue
            runs = [seeds[s] for s in sorted(seeds)]
            mean, lo, hi = bootstrap(runs)
            summary[m][c] = {"per_seed": {s: [sum(seeds[s]), len(seeds[s])] for s in sorted(seeds)},
                             "mean": mean, "ci95": [lo, hi]}
            ks = ", ".join(f"{sum(r)}/{len(r)}" for r in runs)
            row.append(f"{ks} -> {100 * mean:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]")
        lines.append(f"| {rows[c]} | " + " | ".join(row) + " |")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "seeds.md").write_text("\n".join(lines) + "\n")
    (out / "seeds.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot(summary, {c: rows[c] for c in conds}, Path(a.figure), a.title)
    print("\n".join(lines))
    a_, _, b_ = a.versus.partition(",")
    if a_ in data and b_ in data:
        gaps = [f"| condition | {a_} minus {b_} (points, 95% interval) | seeds |", "|---|---|---|"]
        for c in conds:
            if data[a_].get(c) and data[b_].get(c):
                ra, rb = ([d[c][s] for s in sorted(d[c])] for d in (data[a_], data[b_]))
                g, lo, hi = gap(ra, rb)
                ci = f"[{100 * lo:+.0f}, {100 * hi:+.0f}]"
                gaps.append(f"| {rows[c]} | {100 * g:+.0f} {ci} | {len(ra)} vs {len(rb)} |")
        (out / "seeds_gap.md").write_text("\n".join(gaps) + "\n")
        print("\n".join(gaps))
    print(f"wrote {out / 'seeds.md'}, {a.figure}")


def plot(summary: dict, conds: dict[str, str], path: Path, title: str = "xArm lift") -> None:
    """Bars per condition (`conds`: name -> label) and method, at the mean, the interval drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(summary)
    x = np.arange(len(conds))
    w = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(1.6 * len(conds) + 2, 5))
    for i, m in enumerate(methods):
        mean = np.array([100 * summary[m][c]["mean"] if c in summary[m] else np.nan for c in conds])
        lo = np.array([100 * summary[m][c]["ci95"][0] if c in summary[m] else np.nan for c in conds])
        hi = np.array([100 * summary[m][c]["ci95"][1] if c in summary[m] else np.nan for c in conds])
        n_seeds = max((len(summary[m][c]["per_seed"]) for c in summary[m]), default=0)
        ax.bar(x + (i - (len(methods) - 1) / 2) * w, mean, w, yerr=[mean - lo, hi - mean], capsize=3,
               label=f"{LABELS.get(m, m)}; {n_seeds} training seed{'s' * (n_seeds != 1)}")
    ax.set_xticks(x, list(conds.values()), rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success (%), mean over training seeds")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2)  # below: never over a bar
    ax.set_title(f"{title}: success, 95% two-level bootstrap interval (seeds, episodes)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
