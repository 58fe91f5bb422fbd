"""`lerobot-p3po visualize --dataset.root=DST_DIR --episode=E --output=E.mp4`: tracked points on video.

A colour per point (annotation order), filled when the point is flagged visible, hollow when not;
the sim's ground-truth landmark of each point as a small cross when the dataset has it. A
points-only keypoint dataset has no video: pass the dataset it was propagated from with
`--source_root=SRC_DIR`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lerobot_p3po.dataset.columns import (
    INFO_ANNOTATION,
    KEYPOINTS,
    KEYPOINTS_2D,
    KEYPOINTS_VISIBLE,
    LANDMARKS_PX,
    landmark_names,
    read_columns,
    read_info,
)
from lerobot_p3po.errors import P3POError, parse_flags

# Distinct colours (RGB), cycled for more points.
PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212)]


@dataclass
class VisualizeDatasetConfig:
    root: str = ""
    repo_id: str = "local/keypoints"


@dataclass
class VisualizeConfig:
    dataset: VisualizeDatasetConfig = field(default_factory=VisualizeDatasetConfig)
    episode: int = 0
    output: str = "episode.mp4"
    camera: str = "observation.image"
    source_root: str | None = None  # the video's dataset when DST_DIR is points-only
    scale: int = 3  # upscaling of the frames (nearest) so the points are easy to see
    show_ground_truth: bool = True  # crosses at the sim's landmarks, when present


def decode_episode(root: Path, camera: str, episode: int) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of one episode of the dataset at `root`."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.dataset.frames import episode_frames

    info = read_info(root, "pass --dataset.root=DST_DIR")
    if info["features"].get(camera, {}).get("dtype") not in ("video", "image"):
        cams = [k for k, f in info["features"].items() if f["dtype"] in ("video", "image")]
        raise P3POError(f"{root} has no camera '{camera}' (cameras: {cams or 'none'}): pass --source_root=SRC_DIR"
                        " of the dataset it was propagated from, or --camera=")
    if not 0 <= episode < info["total_episodes"]:
        raise P3POError(f"{root} has no episode {episode}: is --source_root the dataset these keypoints were "
                        "propagated from?")
    ds = LeRobotDataset("local/source", root=root, episodes=[episode])
    return episode_frames(ds, episode, camera)[0]


def ground_truth_columns(feats: dict, ann_dict: dict) -> list[int] | None:
    """The sim's landmark each point was clicked from, as indices into observation.landmarks_px;
    None (no crosses) when the dataset has no such ground truth (real robot data)."""
    names = ann_dict.get("landmarks")
    if not names or LANDMARKS_PX not in feats:
        return None
    have = landmark_names(feats)
    return [have.index(n) for n in names] if set(names) <= set(have) else None


def draw(frame: np.ndarray, pts: np.ndarray, vis: np.ndarray, labels: list[str], gt: np.ndarray | None,
         scale: int) -> np.ndarray:
    img = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    # OpenCV pixel convention: pixel (u, v) covers [u - 0.5, u + 0.5]; scaled centre is (u + 0.5) s - 0.5.
    def to_screen(p):
        return tuple(round((float(c) + 0.5) * scale - 0.5) for c in p)

    for i, (p, v) in enumerate(zip(pts, vis, strict=True)):
        colour = PALETTE[i % len(PALETTE)]
        if gt is not None:
            cv2.drawMarker(img, to_screen(gt[i]), colour, cv2.MARKER_CROSS, 2 * scale + 2, 1)
        cv2.circle(img, to_screen(p), scale + 2, colour, -1 if v else 1, cv2.LINE_AA)
        cv2.circle(img, to_screen(p), scale + 3, (0, 0, 0), 1, cv2.LINE_AA)
    for i, label in enumerate(labels):  # legend
        colour = PALETTE[i % len(PALETTE)]
        cv2.putText(img, label, (6, 16 + 14 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    return img


def write_mp4(frames: list[np.ndarray], path: Path, fps: int) -> None:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        container = av.open(str(path), "w")
    except ValueError:  # av knows no container for this name
        raise P3POError(f"cannot write a video named {path}: give --output a name ending in .mp4") from None
    with container as out:
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        stream = out.add_stream(codec, rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def visualize(cfg: VisualizeConfig) -> Path:
    root = Path(cfg.dataset.root)
    info = read_info(root, "pass --dataset.root=DST_DIR")
    feats = info["features"]
    if KEYPOINTS_2D not in feats or KEYPOINTS_VISIBLE not in feats:
        raise P3POError(f"{root} has no keypoint columns: run `lerobot-p3po propagate` first")
    ann_dict = (feats.get(KEYPOINTS, {}).get("info") or {}).get(INFO_ANNOTATION)
    if ann_dict is None:
        raise P3POError(f"{root}'s keypoint feature carries no annotation: re-run `lerobot-p3po propagate`")
    if cfg.scale < 1:
        raise P3POError(f"--scale={cfg.scale}: use a whole number of 1 or more")
    labels = list(ann_dict["labels"])
    k = len(labels)
    lm = ground_truth_columns(feats, ann_dict) if cfg.show_ground_truth else None
    d = read_columns(root, [KEYPOINTS_2D, KEYPOINTS_VISIBLE, "episode_index", *([LANDMARKS_PX] if lm else [])])
    episodes = np.unique(d["episode_index"])
    if cfg.episode not in episodes:
        raise P3POError(f"episode {cfg.episode} is not in {root} (episodes {episodes.min()}-{episodes.max()})")
    rows = d["episode_index"] == cfg.episode
    pts = d[KEYPOINTS_2D][rows].reshape(-1, k, 2)
    vis = d[KEYPOINTS_VISIBLE][rows].reshape(-1, k) > 0.5
    gt = d[LANDMARKS_PX][rows].reshape(len(pts), -1, 2)[:, lm] if lm else None
    frames = decode_episode(Path(cfg.source_root) if cfg.source_root else root, cfg.camera, cfg.episode)
    if len(frames) != len(pts):
        raise P3POError(f"the video has {len(frames)} frames but the keypoints {len(pts)}: is --source_root "
                        "the dataset these keypoints were propagated from?")
    out = [draw(f, p, v, labels, None if gt is None else gt[t], cfg.scale)
           for t, (f, p, v) in enumerate(zip(frames, pts, vis, strict=True))]
    write_mp4(out, Path(cfg.output), info["fps"])
    cv2.imwrite(str(Path(cfg.output).with_suffix(".png")), cv2.cvtColor(out[len(out) // 2], cv2.COLOR_RGB2BGR))
    print(f"wrote {cfg.output} ({len(out)} frames; middle frame as {Path(cfg.output).with_suffix('.png')})")
    return Path(cfg.output)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_flags(VisualizeConfig, argv)
    if not cfg.dataset.root:
        raise P3POError("pass --dataset.root=DST_DIR (a dataset written by `lerobot-p3po propagate`)")
    visualize(cfg)
    return 0
