"""`lerobot-p3po propagate`: one annotation -> keypoint columns on every frame of a dataset (paper §IV-A).

    lerobot-p3po propagate --dataset.repo_id=SRC --dataset.root=SRC_DIR --annotation=ann.json \
        --output.repo_id=DST --output.root=DST_DIR [--correspondence=classical|dift|dinov2] \
        [--tracker=classical|cotracker] [--depth=dataset|depth_anything|none] [--frame=camera|world] \
        [--output.points_only=false] [--push_to_hub=false]

Per episode, the KeypointPipeline runs semantic correspondence on the first frame and the online
tracker on every later frame (as at deployment), then lifts the points to 3D with depth and the
camera intrinsics. A NEW dataset is written (the source is only read) with

  observation.keypoints          float32 (K*3,)  names <label>.x/.y/.z, metres, camera frame
                                                 (or world frame with --frame=world)
  observation.keypoints_2d       float32 (K*2,)  names <label>.u/.v, pixels
  observation.keypoints_visible  float32 (K,)    1 where the point is visible

their statistics in meta/stats.json, the annotation (`info["p3po_annotation"]`, reference image
included) and the pipeline settings (`info["p3po_pipeline"]`; names in dataset/columns.py) in the `info` of
`observation.keypoints`, and a dataset card (README.md). `--output.points_only=true` drops the
video/image columns for a smaller copy (p3po decodes no video in training either way).

Each finished episode is cached under `<output.root>.partial/episodes/`; an interrupted run
resumes from there when re-run with the same flags, and the final dataset appears at
`<output.root>` only when complete. The same input gives the same output.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence.dift import DIFTOptions
from lerobot_p3po.correspondence.dinov2 import DINOv2Options
from lerobot_p3po.dataset.columns import (
    INFO_ANNOTATION,
    INFO_PIPELINE,
    KEYPOINTS,
    KEYPOINTS_2D,
    KEYPOINTS_VISIBLE,
    keypoint_features,
    read_columns,
    read_info,
    write_column_stats,
)
from lerobot_p3po.dataset.frames import episode_frames
from lerobot_p3po.depth.depth_anything import DepthAnythingOptions
from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings
from lerobot_p3po.tracking.cotracker import CoTrackerOptions

log = logging.getLogger("lerobot_p3po.propagate")

PARTIAL_SUFFIX = ".partial"


@dataclass
class SourceDatasetConfig:
    repo_id: str = ""  # the source dataset (read only)
    root: str | None = None  # its local folder


@dataclass
class OutputDatasetConfig:
    repo_id: str = ""  # the new keypoint dataset
    root: str | None = None  # where to write it; must not exist
    points_only: bool = False  # drop video/image columns (a smaller copy; p3po trains as fast on either)


@dataclass
class PropagateConfig:
    dataset: SourceDatasetConfig = field(default_factory=SourceDatasetConfig)
    annotation: str = ""  # annotation JSON from `lerobot-p3po annotate` (its PNG beside it)
    output: OutputDatasetConfig = field(default_factory=OutputDatasetConfig)
    correspondence: str = "classical"  # classical | dift | dinov2
    tracker: str = "classical"  # classical | cotracker
    depth: str = "dataset"  # dataset (the recorded depth) | depth_anything | none (2D, z = 0)
    frame: str = "camera"  # camera | world (world needs camera_extrinsics)
    camera: str | None = None  # image key; default: the annotation's camera
    depth_key: str = "observation.depth"  # depth key for --depth=dataset
    depth_window: int = 2  # lifting reads the median valid depth in a (2w+1)^2 window
    dift: DIFTOptions = field(default_factory=DIFTOptions)
    dinov2: DINOv2Options = field(default_factory=DINOv2Options)
    depth_anything: DepthAnythingOptions = field(default_factory=DepthAnythingOptions)
    cotracker: CoTrackerOptions = field(default_factory=CoTrackerOptions)
    push_to_hub: bool = False  # upload the result with LeRobot's own push_to_hub
    private: bool = False  # with --push_to_hub: a private Hub repo


# ---- inputs --------------------------------------------------------------------------------------
def pipeline_settings(cfg: PropagateConfig) -> PipelineSettings:
    options = {}  # the flag group of each chosen deep backend (--dift.*, --cotracker.*, ...)
    for stage, name in (("correspondence", cfg.correspondence), ("tracker", cfg.tracker), ("depth", cfg.depth)):
        opts = getattr(cfg, name, None)
        if opts is not None and hasattr(opts, "__dataclass_fields__"):
            options[stage] = asdict(opts)
    return PipelineSettings(
        correspondence=cfg.correspondence, tracker=cfg.tracker, depth=cfg.depth, frame=cfg.frame,
        depth_window=cfg.depth_window, options=options,
    ).validate()


def check_inputs(cfg: PropagateConfig) -> tuple[Path, Path, dict, Annotation, PipelineSettings, str]:
    if not cfg.dataset.root:
        raise P3POError("pass --dataset.root=SRC_DIR (the dataset to propagate the points onto)")
    if not cfg.output.root:
        raise P3POError("pass --output.root=DST_DIR (a new folder for the keypoint dataset)")
    if not cfg.annotation:
        raise P3POError("pass --annotation=FILE (made with `lerobot-p3po annotate`)")
    src, dst = Path(cfg.dataset.root).resolve(), Path(cfg.output.root).resolve()
    info = read_info(src, "check --dataset.root")
    if dst == src or src in dst.parents:
        raise P3POError(f"--output.root={dst} is inside the source dataset: write the keypoints elsewhere")
    if dst.exists():
        raise P3POError(f"{dst} already exists: choose another --output.root or delete it")
    settings = pipeline_settings(cfg)
    ann = Annotation.load(cfg.annotation)
    if ann.image is None:
        raise P3POError(f"{cfg.annotation} has no reference image: re-save it with `lerobot-p3po annotate`")
    feats = info["features"]
    camera = cfg.camera or ann.camera
    if camera not in feats or feats[camera]["dtype"] not in ("video", "image"):
        cams = [k for k, f in feats.items() if f["dtype"] in ("video", "image")]
        raise P3POError(f"the dataset has no camera '{camera}' (cameras: {cams or 'none'}): pass --camera=KEY")
    shape = feats[camera]["shape"]
    ann.check_image_size(shape[0], shape[1], what=f"the dataset's {camera}")
    cam_info = feats[camera].get("info") or {}
    if settings.depth == "dataset" and cfg.depth_key not in feats:
        raise P3POError(
            f"--depth=dataset but the dataset has no depth column '{cfg.depth_key}': "
            "use --depth=depth_anything or --depth=none (or --depth_key=KEY)"
        )
    if settings.depth != "none" and "camera_intrinsics" not in cam_info:
        raise P3POError(
            f"lifting to 3D needs camera intrinsics, but {camera}'s info has no 'camera_intrinsics': "
            "add them to the feature's info or use --depth=none"
        )
    if settings.frame == "world":
        if "camera_extrinsics" not in cam_info:
            raise P3POError(f"--frame=world needs 'camera_extrinsics' in {camera}'s info: use --frame=camera")
        r = np.asarray(cam_info["camera_extrinsics"], np.float64).reshape(4, 4)[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
            raise P3POError(
                f"{camera}'s camera_extrinsics is not a rigid world_from_camera transform (rotation "
                f"{r.round(3).tolist()}): fix the recording's calibration or use --frame=camera"
            )
    return src, dst, info, ann, settings, camera


def run_key(ann: Annotation, settings: PipelineSettings, camera: str, src_info: dict) -> str:
    """What must match for cached episodes to be reused."""
    blob = json.dumps(
        {"annotation": ann.to_dict(with_image=True) | {"created": ""}, "settings": asdict(settings),
         "camera": camera, "frames": src_info.get("total_frames"), "episodes": src_info.get("total_episodes")},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


# ---- propagation ---------------------------------------------------------------------------------
def propagate_episode(pipe: KeypointPipeline, rgb, depth, intrinsics, extrinsics) -> dict[str, np.ndarray]:
    pipe.reset()
    k3, k2, vis = [], [], []
    for t in range(len(rgb)):
        fr = pipe(rgb[t], None if depth is None else depth[t], intrinsics, extrinsics)
        k3.append(fr.points_3d)
        k2.append(fr.points_2d)
        vis.append(fr.visible)
    return {"keypoints": np.stack(k3).astype(np.float32), "keypoints_2d": np.stack(k2).astype(np.float32),
            "visible": np.stack(vis).astype(np.float32)}


def write_card(root: Path, cfg: PropagateConfig, ann: Annotation, settings: PipelineSettings, info: dict,
               src_repo: str) -> None:
    labels = ", ".join(f"`{lab}`" for lab in ann.labels)
    unit = f"metres in the {settings.frame} frame" if settings.depth != "none" else "pixels, z = 0"
    text = f"""---
license: apache-2.0
task_categories:
- robotics
tags:
- LeRobot
- p3po
- keypoints
configs:
- config_name: default
  data_files: data/*/*.parquet
---

# {cfg.output.repo_id}

Keypoint-augmented copy of `{src_repo}` made by `lerobot-p3po propagate` (P3-PO, "Prescriptive
Point Priors for Robot Policies"): {ann.num_points} points ({labels}) clicked once on episode
{ann.episode}, frame {ann.frame} of `{ann.source_repo_id or src_repo}`, propagated to every frame.

| column | shape | content |
|---|---|---|
| `{KEYPOINTS}` | ({3 * ann.num_points},) | 3D points, {unit} |
| `{KEYPOINTS_2D}` | ({2 * ann.num_points},) | pixels (u, v), OpenCV convention |
| `{KEYPOINTS_VISIBLE}` | ({ann.num_points},) | 1 = visible, 0 = occluded or lost |

- correspondence: `{settings.correspondence}`, tracking: `{settings.tracker}` (online, one frame per
  step), depth: `{settings.depth}`, frame: `{settings.frame}`.
- The annotation (with its reference image, PNG base64) is in `meta/info.json` under
  `features["{KEYPOINTS}"]["info"]["{INFO_ANNOTATION}"]`, the pipeline settings under `["{INFO_PIPELINE}"]`.
- {"Points only: video/image columns of the source were dropped." if cfg.output.points_only else
   "All columns of the source are kept."}
- {info.get("total_episodes")} episodes, {info.get("total_frames")} frames, {info.get("fps")} fps.

Train a point policy: `lerobot-train --dataset.repo_id={cfg.output.repo_id} --policy.type=p3po`.
"""
    (root / "README.md").write_text(text)


def propagate(cfg: PropagateConfig) -> Path:
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src, dst, info, ann, settings, camera = check_inputs(cfg)
    # The backends load (and fail, e.g. a deep model without weights) before anything is written.
    pipe = KeypointPipeline(ann, settings)
    partial = dst.with_name(dst.name + PARTIAL_SUFFIX)
    cache = partial / "episodes"
    key = run_key(ann, settings, camera, info)
    key_file = partial / "run_key.txt"
    if partial.exists():
        if not key_file.is_file() or key_file.read_text().strip() != key:
            raise P3POError(
                f"{partial} holds an interrupted run with other inputs or flags: delete it, or re-run with "
                "the same flags to resume"
            )
        log.info("resuming from %s", partial)
    cache.mkdir(parents=True, exist_ok=True)
    key_file.write_text(key + "\n")

    src_repo = cfg.dataset.repo_id or f"local/{src.name}"
    ds = LeRobotDataset(src_repo, root=src)
    cam_info = info["features"][camera].get("info") or {}
    k = np.asarray(cam_info["camera_intrinsics"], np.float64).reshape(3, 3) if "camera_intrinsics" in cam_info else None
    t = np.asarray(cam_info["camera_extrinsics"], np.float64).reshape(4, 4) if "camera_extrinsics" in cam_info else None
    depth_key = cfg.depth_key if settings.depth == "dataset" else None

    episodes = list(range(ds.meta.total_episodes))
    for ep in tqdm(episodes, desc="propagating", unit="ep"):
        out = cache / f"episode_{ep:06d}.npz"
        if out.is_file():
            continue
        rgb, depth = episode_frames(ds, ep, camera, depth_key)
        res = propagate_episode(pipe, rgb, depth, k, t)
        tmp = out.with_name(out.stem + ".tmp.npz")
        np.savez(tmp, **res)
        tmp.replace(out)

    # Assemble: the cached episodes as columns, in the source's row order.
    rows = read_columns(src, ["episode_index", "frame_index"])  # the row order dataset_tools copies
    eps, frames = rows["episode_index"], rows["frame_index"]
    per_ep = {ep: dict(np.load(cache / f"episode_{ep:06d}.npz")) for ep in episodes}
    for ep, r in per_ep.items():
        n = int((eps == ep).sum())
        if len(r["keypoints"]) != n:
            raise P3POError(f"cached episode {ep} has {len(r['keypoints'])} frames, the dataset {n}: delete {partial}")
    cols = {name: np.stack([per_ep[e][name][f] for e, f in zip(eps, frames, strict=True)])
            for name in ("keypoints", "keypoints_2d", "visible")}
    feats = keypoint_features(ann, settings, camera)
    values = {KEYPOINTS: cols["keypoints"].reshape(len(eps), -1),
              KEYPOINTS_2D: cols["keypoints_2d"].reshape(len(eps), -1),
              KEYPOINTS_VISIBLE: cols["visible"].reshape(len(eps), -1)}
    remove = None
    if cfg.output.points_only:
        remove = [n for n, f in info["features"].items() if f["dtype"] in ("video", "image")] or None
    assembled = partial / "dataset"
    if assembled.exists():
        shutil.rmtree(assembled)
    new = modify_features(ds, add_features={n: (values[n], feats[n]) for n in feats}, remove_features=remove,
                          output_dir=assembled, repo_id=cfg.output.repo_id or f"local/{dst.name}")
    del new

    write_column_stats(assembled, values, feats, eps)
    write_card(assembled, cfg, ann, settings, json.loads((assembled / "meta" / "info.json").read_text()), src_repo)
    assembled.rename(dst)
    shutil.rmtree(partial)
    print(f"propagated {ann.num_points} points over {len(episodes)} episodes -> {dst}")
    if cfg.push_to_hub:
        out_ds = LeRobotDataset(cfg.output.repo_id, root=dst)
        out_ds.push_to_hub(private=cfg.private, tags=["p3po", "keypoints"])
    return dst


def main(argv: list[str] | None = None) -> int:
    # This command owns the process: our progress at INFO, LeRobot's per-episode chatter only from WARNING.
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("lerobot").setLevel(logging.WARNING)
    cfg = parse_flags(PropagateConfig, argv)
    propagate(cfg)
    return 0
