"""`lerobot-p3po score-keypoints --dataset.root=DST_DIR`: propagated keypoints vs the sim's truth.

Each annotated point is matched to the ground-truth landmark it was clicked from (the annotation's
`landmarks` names, e.g. from `annotate --from_landmarks`). On frames where the landmark is visible:
median and 90th-percentile pixel error and the shares within 3, 5 and 8 px. TAP-Vid metrics
(Doersch et al. 2022): delta_avg (share of visible points within 1, 2, 4, 8, 16 px, averaged),
occlusion accuracy of the visibility flags over all frames, and average Jaccard. The first frame of
each episode (correspondence only, the annotated episode excluded) is reported separately, and
every figure per point and, on the xArm sim, per episode phase (approach: gripper open; grasp: the
first 40 steps of closing; lift: after).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.columns import (
    INFO_ANNOTATION,
    KEYPOINTS,
    KEYPOINTS_2D,
    KEYPOINTS_VISIBLE,
    LANDMARKS_PX,
    LANDMARKS_VISIBLE,
    landmark_names,
    read_columns,
    read_info,
)
from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.sims.xarm.expert import episode_phases

THRESHOLDS_PX = (1, 2, 4, 8, 16)


@dataclass
class ScoreDatasetConfig:
    root: str = ""
    repo_id: str = "local/keypoints"  # unused: the dataset is read from its files


@dataclass
class ScoreConfig:
    dataset: ScoreDatasetConfig = field(default_factory=ScoreDatasetConfig)
    output_json: str | None = None  # also write every figure as JSON here


def load_columns(root: Path) -> tuple[dict, dict[str, np.ndarray]]:
    feats = read_info(root, "pass --dataset.root=DST_DIR")["features"]
    need = [KEYPOINTS_2D, KEYPOINTS_VISIBLE]
    if any(k not in feats for k in need):
        raise P3POError(f"{root} has no keypoint columns: run `lerobot-p3po propagate` first")
    if LANDMARKS_PX not in feats:
        raise P3POError(f"{root} has no ground-truth landmarks: score-keypoints needs a sim dataset")
    return feats, read_columns(root, [*need, LANDMARKS_PX, LANDMARKS_VISIBLE, "action", "episode_index",
                                      "frame_index"])


def match_landmarks(feats: dict) -> tuple[Annotation, list[int]]:
    ann_dict = (feats[KEYPOINTS].get("info") or {}).get(INFO_ANNOTATION)
    if ann_dict is None:
        raise P3POError("the keypoint feature carries no annotation: re-run `lerobot-p3po propagate`")
    ann = Annotation.from_dict(ann_dict)
    if not ann.landmarks:
        raise P3POError(
            "the annotation names no ground-truth landmarks: annotate with --from_landmarks=... to score"
        )
    names = landmark_names(feats)
    missing = [n for n in ann.landmarks if n not in names]
    if missing:
        raise P3POError(f"landmarks {missing} are not in this dataset's ground truth ({names})")
    return ann, [names.index(n) for n in ann.landmarks]


def metrics(err: np.ndarray, gt_vis: np.ndarray, pred_vis: np.ndarray) -> dict[str, float]:
    """err, gt_vis, pred_vis: arrays of the same shape (frames x points, flattened or not)."""
    err, gt_vis, pred_vis = err.ravel(), gt_vis.ravel().astype(bool), pred_vis.ravel().astype(bool)
    e = err[gt_vis]
    out = {"n_visible": int(gt_vis.sum()), "n": int(err.size)}
    if e.size:
        out |= {
            "median_px": float(np.median(e)),
            "p90_px": float(np.percentile(e, 90)),
            "within3": float((e <= 3).mean()),
            "within5": float((e <= 5).mean()),
            "within8": float((e <= 8).mean()),
            "delta_avg": float(np.mean([(e < d).mean() for d in THRESHOLDS_PX])),
        }
    out["oa"] = float((gt_vis == pred_vis).mean()) if err.size else float("nan")
    jac = []
    for d in THRESHOLDS_PX:
        close = err < d
        tp = (gt_vis & pred_vis & close).sum()
        fp = (pred_vis & ~(gt_vis & close)).sum()
        fn = (gt_vis & ~(pred_vis & close)).sum()
        jac.append(tp / max(tp + fp + fn, 1))
    out["aj"] = float(np.mean(jac))
    return out


def _robot_type(root: Path) -> str | None:
    return json.loads((Path(root) / "meta/info.json").read_text()).get("robot_type")


def score(root: Path) -> dict:
    feats, d = load_columns(root)
    ann, lm = match_landmarks(feats)
    k = ann.num_points
    pred = d[KEYPOINTS_2D].reshape(-1, k, 2)
    pred_vis = d[KEYPOINTS_VISIBLE].reshape(-1, k) > 0.5
    gt = d[LANDMARKS_PX].reshape(len(pred), -1, 2)[:, lm]
    gt_vis = d[LANDMARKS_VISIBLE].reshape(len(pred), -1)[:, lm] > 0.5
    err = np.linalg.norm(pred - gt, axis=-1)
    res: dict = {"overall": metrics(err, gt_vis, pred_vis), "points": {}, "phases": {}}
    for i, label in enumerate(ann.labels):
        res["points"][f"{label} ({ann.landmarks[i]})"] = metrics(err[:, i], gt_vis[:, i], pred_vis[:, i])
    if _robot_type(root) == "xarm7":  # the phases of the xArm sim's expert
        ph = episode_phases(d["action"], d["episode_index"])
        for name in ("approach", "grasp", "lift"):
            m = ph == name
            if m.any():
                res["phases"][name] = metrics(err[m], gt_vis[m], pred_vis[m])
    first = (d["frame_index"] == 0) & (d["episode_index"] != ann.episode)
    if first.any():
        res["first_frame"] = metrics(err[first], gt_vis[first], pred_vis[first])
    res["episodes"] = len(np.unique(d["episode_index"]))
    return res


def _fmt(m: dict) -> str:
    if "median_px" not in m:
        return f"no visible frames (n={m['n']})"
    return (f"median_px={m['median_px']:.3f} p90_px={m['p90_px']:.3f} within3={m['within3']:.3f} "
            f"within5={m['within5']:.3f} within8={m['within8']:.3f} delta_avg={m['delta_avg']:.3f} "
            f"oa={m['oa']:.3f} aj={m['aj']:.3f}")


def report(res: dict) -> str:
    lines = [f"keypoints over {res['episodes']} episodes ({res['overall']['n_visible']} visible point-frames)"]
    for name, m in res["points"].items():
        lines.append(f"point {name}: {_fmt(m)}")
    for name, m in res["phases"].items():
        lines.append(f"phase {name}: {_fmt(m)}")
    if "first_frame" in res:
        lines.append(f"first frame (correspondence only): {_fmt(res['first_frame'])}")
    lines.append(f"overall: {_fmt(res['overall'])}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_flags(ScoreConfig, argv)
    if not cfg.dataset.root:
        raise P3POError("pass --dataset.root=DST_DIR (a dataset written by `lerobot-p3po propagate`)")
    res = score(Path(cfg.dataset.root))
    if cfg.output_json:
        Path(cfg.output_json).write_text(json.dumps(res, indent=2) + "\n")
    print(report(res))
    return 0
