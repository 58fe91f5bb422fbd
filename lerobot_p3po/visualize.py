"""`lerobot-p3po visualize --dataset.root=DST_DIR --episode=E --output=E.mp4`: tracked points on video.

A colour per point (annotation order), filled when the point is flagged visible, hollow when not;
the sim's ground-truth landmark of each point as a small cross when the dataset has it. A
points-only keypoint dataset has no video: pass the dataset it was propagated from with
`--source_root=SRC_DIR`.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.scoring import load_columns, match_landmarks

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


def episode_frames(root: Path, camera: str, episode: int) -> list[np.ndarray]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = json.loads((root / "meta" / "info.json").read_text())
    if camera not in info["features"]:
        cams = [k for k, f in info["features"].items() if f["dtype"] in ("video", "image")]
        raise P3POError(f"{root} has no camera '{camera}' (cameras: {cams or 'none'}): pass --source_root=SRC_DIR"
                        " of the dataset it was propagated from, or --camera=")
    ds = LeRobotDataset("local/source", root=root, episodes=[episode])
    frames = []
    for i in tqdm(range(len(ds)), desc=f"decoding episode {episode}", leave=False):
        img = ds[i][camera]
        frames.append((img.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8))
    return frames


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
    with av.open(str(path), "w") as out:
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
    feats, d = load_columns(root) if (root / "meta" / "info.json").is_file() else (None, None)
    if feats is None:
        raise P3POError(f"{root} is not a LeRobot dataset: pass --dataset.root=DST_DIR")
    episodes = np.unique(d["episode_index"])
    if cfg.episode not in episodes:
        raise P3POError(f"episode {cfg.episode} is not in {root} (episodes {episodes.min()}-{episodes.max()})")
    ann_dict = feats["observation.keypoints"]["info"]["p3po_annotation"]
    labels = list(ann_dict["labels"])
    k = len(labels)
    rows = d["episode_index"] == cfg.episode
    pts = d["observation.keypoints_2d"][rows].reshape(-1, k, 2)
    vis = d["observation.keypoints_visible"][rows].reshape(-1, k) > 0.5
    gt = None
    if cfg.show_ground_truth and ann_dict.get("landmarks"):
        _, lm = match_landmarks(feats)
        gt = d["observation.landmarks_px"][rows].reshape(len(pts), -1, 2)[:, lm]
    video_root = Path(cfg.source_root) if cfg.source_root else root
    frames = episode_frames(video_root, cfg.camera, cfg.episode)
    if len(frames) != len(pts):
        raise P3POError(f"the video has {len(frames)} frames but the keypoints {len(pts)}: is --source_root "
                        "the dataset these keypoints were propagated from?")
    fps = json.loads((root / "meta" / "info.json").read_text())["fps"]
    out = [draw(f, p, v, labels, None if gt is None else gt[t], cfg.scale)
           for t, (f, p, v) in enumerate(zip(frames, pts, vis, strict=True))]
    write_mp4(out, Path(cfg.output), fps)
    cv2.imwrite(str(Path(cfg.output).with_suffix(".png")), cv2.cvtColor(out[len(out) // 2], cv2.COLOR_RGB2BGR))
    print(f"wrote {cfg.output} ({len(out)} frames; middle frame as {Path(cfg.output).with_suffix('.png')})")
    return Path(cfg.output)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_flags(VisualizeConfig, argv)
    if not cfg.dataset.root:
        raise P3POError("pass --dataset.root=DST_DIR (a dataset written by `lerobot-p3po propagate`)")
    visualize(cfg)
    return 0
