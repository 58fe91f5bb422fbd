"""`lerobot-p3po propagate`: one annotation -> keypoint columns on every frame of a dataset (paper §IV-A).

    lerobot-p3po propagate --dataset.repo_id=SRC [--dataset.root=SRC_DIR] --annotation=ann.json \
        --output.repo_id=DST [--output.root=DST_DIR] [--correspondence=classical|dift|dinov2] \
        [--tracker=classical|cotracker] [--depth=dataset|depth_anything|none] [--depth_key=KEY] \
        [--intrinsics=fx,fy,cx,cy|FILE.json] [--frame=camera|world] [--output.points_only=false] \
        [--push_to_hub=false]

Without --dataset.root the source is found as LeRobot finds it (dataset/source.py: its local
folder HF_LEROBOT_HOME/<repo_id>, then its Hub cache; offline with HF_HUB_OFFLINE=1); without
--output.root the output goes where LeRobot looks for it, HF_LEROBOT_HOME/<output.repo_id>.

Per episode, the KeypointPipeline runs semantic correspondence on the first frame and the online
tracker on every later frame (as at deployment), then lifts the points to 3D with depth and the
camera intrinsics; an annotation on several cameras runs one pipeline per camera, each on its own
stream (pipeline.MultiCameraPipeline), and its points are one vector in annotation order, named
`<camera>/<label>` (Annotation.point_names). A NEW dataset is written (the source is only read) with

  observation.keypoints          float32 (K*3,)  names <label>.x/.y/.z, metres, camera frame
                                                 (or world frame with --frame=world)
  observation.keypoints_2d       float32 (K*2,)  names <label>.u/.v, pixels
  observation.keypoints_visible  float32 (K,)    1 where the point is visible

their statistics in meta/stats.json, the annotation (`info["p3po_annotation"]`, reference image
included), the pipeline settings (`info["p3po_pipeline"]`; names in dataset/columns.py) and the
camera intrinsics used (`info["camera_intrinsics"]`, also written into the camera feature's info)
in the `info` of `observation.keypoints`, the annotation files under `p3po/`, and a dataset card
(README.md). `--output.points_only=true` drops the video/image columns for a smaller copy (p3po
decodes no video in training either way).

Depth with --depth=dataset: `--depth_key`, else found by convention (dataset/frames.py
find_depth_key): `<camera>_depth` (LeRobot's robots with a RealSense), `observation.depth` (our
sims), or the one feature flagged `is_depth_map`. Lifting to 3D needs the camera's intrinsics:
its feature info's `camera_intrinsics`, or --intrinsics (lerobot_p3po/calibration.py).

Each finished episode is cached under `<output.root>.partial/episodes/`; an interrupted run
resumes from there when re-run with the same flags, and the final dataset appears at
`<output.root>` only when complete. The same input gives the same output. With --push_to_hub=true
the finished output is pushed (lerobot_p3po/hub.py); if the push fails, re-running the same command
finds the finished output (same inputs and flags) and only pushes.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from lerobot_p3po import calibration, hub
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
from lerobot_p3po.dataset.frames import episode_frames, find_depth_key
from lerobot_p3po.dataset.source import locate_dataset
from lerobot_p3po.depth.depth_anything import DepthAnythingOptions
from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.pipeline import MultiCameraPipeline, PipelineSettings
from lerobot_p3po.tracking.cotracker import CoTrackerOptions

log = logging.getLogger("lerobot_p3po.propagate")

PARTIAL_SUFFIX = ".partial"


@dataclass
class SourceDatasetConfig:
    repo_id: str = ""  # the source dataset (read only)
    root: str | None = None  # its local folder; default: found as LeRobot finds repo_id (cache, Hub)


@dataclass
class OutputDatasetConfig:
    repo_id: str = ""  # the new keypoint dataset
    root: str | None = None  # where to write it; must not exist; default: HF_LEROBOT_HOME/<repo_id>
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
    # depth column for --depth=dataset; default: <camera>_depth, observation.depth, or the is_depth_map one
    depth_key: str | None = None
    intrinsics: str | None = None  # fx,fy,cx,cy (the camera used) or a JSON file {camera key: 3x3 K}
    depth_window: int = 2  # lifting reads the median valid depth in a (2w+1)^2 window
    top_faces: bool = True  # points on a box's or cube's top face go on the face measured from the depth
    dift: DIFTOptions = field(default_factory=DIFTOptions)
    dinov2: DINOv2Options = field(default_factory=DINOv2Options)
    depth_anything: DepthAnythingOptions = field(default_factory=DepthAnythingOptions)
    cotracker: CoTrackerOptions = field(default_factory=CoTrackerOptions)
    push_to_hub: bool = False  # upload the result with LeRobot's own push_to_hub (to --output.repo_id)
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
        depth_window=cfg.depth_window, top_faces=cfg.top_faces, options=options,
    ).validate()


@dataclass
class Inputs:
    """Everything propagate reads, checked before anything is written."""

    src: Path
    dst: Path
    info: dict  # the source's meta/info.json
    ann: Annotation
    settings: PipelineSettings
    camera: str  # the dataset camera of the annotation's first camera
    depth_key: str | None  # with --depth=dataset: the first camera's
    intrinsics: dict[str, np.ndarray]  # per camera key (the propagated ones, and any --intrinsics names)
    intrinsics_source: str  # '--intrinsics', 'dataset info' or ''
    extrinsics: np.ndarray | None  # the first camera's, where the recording has them
    # Several cameras: each annotated camera -> the dataset camera read for it (the same key, unless
    # --camera renames a one-camera annotation's), and per annotated camera its depth key and extrinsics.
    sources: dict[str, str] = field(default_factory=dict)
    depth_keys: dict[str, str | None] = field(default_factory=dict)
    extrinsics_of: dict[str, np.ndarray | None] = field(default_factory=dict)


def output_root(cfg: PropagateConfig) -> Path:
    if cfg.output.root:
        return Path(cfg.output.root).expanduser().resolve()
    if not cfg.output.repo_id:
        raise P3POError("pass --output.repo_id=USER/NAME (and optionally --output.root=DST_DIR) for the new dataset")
    from lerobot.utils import constants

    return (Path(constants.HF_LEROBOT_HOME) / cfg.output.repo_id).resolve()  # where LeRobot will look for it


def check_inputs(cfg: PropagateConfig, dst_may_exist: bool = False) -> Inputs:
    if not cfg.annotation:
        raise P3POError("pass --annotation=FILE (made with `lerobot-p3po annotate`)")
    src = locate_dataset(cfg.dataset.repo_id, cfg.dataset.root).resolve()
    dst = output_root(cfg)
    info = read_info(src, "check --dataset.root")
    if dst == src or src in dst.parents:
        raise P3POError(f"--output.root={dst} is inside the source dataset: write the keypoints elsewhere")
    if dst.exists() and not dst_may_exist:
        raise P3POError(f"{dst} already exists: choose another --output.root or delete it (or, if this command "
                        "made it, add --push_to_hub=true to push it)")
    settings = pipeline_settings(cfg)
    ann = Annotation.load(cfg.annotation)
    if ann.image is None:
        raise P3POError(f"{cfg.annotation} has no reference image: re-save it with `lerobot-p3po annotate`")
    feats = info["features"]
    cams = [k for k, f in feats.items() if f["dtype"] in ("video", "image")]
    if cfg.camera and len(ann.camera_names) > 1:
        raise P3POError(f"--camera renames a one-camera annotation's camera, but {cfg.annotation} has points on "
                        f"{', '.join(ann.camera_names)}: leave --camera out")
    sources = {c: cfg.camera or c for c in ann.camera_names}
    missing = [c for c in sources.values() if c not in cams]
    if missing:
        shown = ", ".join(f"'{c}'" for c in missing)
        raise P3POError(f"the dataset has no camera {shown}, on which the annotation has points (cameras: "
                        f"{', '.join(cams) or 'none'}): pass --camera=KEY or annotate this dataset")
    if cfg.intrinsics and len(sources) > 1 and None in calibration.parse_intrinsics(cfg.intrinsics):
        raise P3POError("--intrinsics=fx,fy,cx,cy is for one camera, and the annotation has several: give a JSON "
                        "file mapping each camera key to its 3x3 K")
    intrinsics, depth_keys, extrinsics_of, source = {}, {}, {}, ""
    for c, camera in sources.items():
        shape = feats[camera]["shape"]
        ann.for_camera(c).check_image_size(shape[0], shape[1], what=f"the dataset's {camera}")
        depth_keys[c] = find_depth_key(feats, camera, cfg.depth_key if len(sources) == 1 else None) \
            if settings.depth == "dataset" else None
        k_of, src_of = calibration.resolve_intrinsics(feats, camera, cfg.intrinsics)
        intrinsics |= k_of
        source = source or src_of
        if settings.depth != "none" and camera not in intrinsics:
            raise P3POError(
                f"lifting to 3D needs {camera}'s intrinsics and its info has no 'camera_intrinsics': pass "
                "--intrinsics=fx,fy,cx,cy (or a JSON file of 3x3 matrices per camera), or use --depth=none (2D points)"
            )
        # The extrinsics wherever the recording has them: world-frame points need them, an annotation whose
        # top faces are named after the world's axes uses them (top_face.py), and the tracker turns a hand
        # about the world's vertical with them (tracking/shape3d.py), in either output frame alike.
        fix = "fix the recording's calibration" + (" or use --frame=camera" if settings.frame == "world" else "")
        extrinsics_of[c] = calibration.dataset_extrinsics(feats, camera, fix)
        if extrinsics_of[c] is None and settings.frame == "world":
            raise P3POError(f"--frame=world needs 'camera_extrinsics' in {camera}'s info: use --frame=camera")
    first = ann.camera_names[0]
    camera, depth_key, extrinsics = sources[first], depth_keys[first], extrinsics_of[first]
    if cfg.push_to_hub:
        hub.check_repo_id(cfg.output.repo_id, "--output.repo_id")  # before hours of propagation, not after
    return Inputs(src, dst, info, ann, settings, camera, depth_key, intrinsics, source, extrinsics, sources,
                  depth_keys, extrinsics_of)


def run_key(inp: Inputs) -> str:
    """What must match for cached episodes (or a finished output) to be reused."""
    blob = json.dumps(
        {"annotation": inp.ann.to_dict(with_image=True) | {"created": ""}, "settings": asdict(inp.settings),
         "camera": inp.camera, "depth_key": inp.depth_key, "sources": inp.sources, "depth_keys": inp.depth_keys,
         "intrinsics": {c: k.tolist() for c, k in sorted(inp.intrinsics.items())},
         "frames": inp.info.get("total_frames"), "episodes": inp.info.get("total_episodes")},
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


# ---- propagation ---------------------------------------------------------------------------------
def starts_of(first: np.ndarray) -> list[list[float]]:
    """Where the points start in the dataset (Annotation.starts): `first` (E, K, 2), each episode's
    first-frame points -> per point [x, y, spread], the median position and the RMS distance from it."""
    first = np.asarray(first, np.float64).reshape(len(first), -1, 2)
    med = np.median(first, axis=0)
    spread = np.sqrt(((first - med) ** 2).sum(-1).mean(0))
    return [[round(float(x), 2), round(float(y), 2), round(float(r), 2)] for (x, y), r in zip(med, spread, strict=True)]


def propagate_episode(pipe: MultiCameraPipeline, rgb: dict, depth: dict, intrinsics: dict, extrinsics: dict
                      ) -> dict[str, np.ndarray]:
    """One episode through the pipeline; each argument maps the annotation's cameras to their frames
    (T, H, W, 3), depth (T, H, W) or None, K and world_from_camera (or None)."""
    pipe.reset()
    k3, k2, vis = [], [], []
    lengths = {c: len(v) for c, v in rgb.items()}
    if len(set(lengths.values())) != 1:
        raise P3POError(f"the cameras of an episode have different frame counts {lengths}: re-record it")
    for t in range(next(iter(lengths.values()))):
        fr = pipe({c: v[t] for c, v in rgb.items()}, {c: None if d is None else d[t] for c, d in depth.items()},
                  intrinsics, extrinsics)
        k3.append(fr.points_3d)
        k2.append(fr.points_2d)
        vis.append(fr.visible)
    return {"keypoints": np.stack(k3).astype(np.float32), "keypoints_2d": np.stack(k2).astype(np.float32),
            "visible": np.stack(vis).astype(np.float32)}


def write_card(root: Path, cfg: PropagateConfig, inp: Inputs, info: dict, src_repo: str) -> None:
    """README.md of the output; `lerobot_p3po.hub.push` makes it the Hub card's description."""
    ann, settings = inp.ann, inp.settings
    labels = ", ".join(f"`{lab}`" for lab in ann.labels)
    unit = (f"3D points, metres in the {settings.frame} frame" if settings.depth != "none"
            else "(u, v, 0): pixels, no depth (--depth=none)")
    images = "\n".join(f"![annotation ({p.stem})](p3po/{p.name})" for p in sorted((root / "p3po").glob("*.png")))
    k = inp.intrinsics.get(inp.camera)
    calib = (f"`{np.round(k, 3).tolist()}` (from {inp.intrinsics_source}); in `meta/info.json` under "
             f"`features[\"{KEYPOINTS}\"][\"info\"][\"camera_intrinsics\"]`" if k is not None else "none (2D points)")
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
{ann.episode}, frame {ann.frame} of `{ann.source_repo_id or src_repo}` (camera `{inp.camera}`), propagated
to every frame.

| column | shape | content |
|---|---|---|
| `{KEYPOINTS}` | ({3 * ann.num_points},) | {unit} |
| `{KEYPOINTS_2D}` | ({2 * ann.num_points},) | pixels (u, v), OpenCV convention |
| `{KEYPOINTS_VISIBLE}` | ({ann.num_points},) | 1 = visible, 0 = occluded or lost |

## Annotation

{images}

The annotation file is `p3po/annotation.json` (the reference image beside it); the same annotation,
image included (PNG base64), is in `meta/info.json` under
`features["{KEYPOINTS}"]["info"]["{INFO_ANNOTATION}"]`.

## Pipeline

- correspondence: `{settings.correspondence}`, tracking: `{settings.tracker}` (online, one frame per
  step), depth: `{settings.depth}`{f" (column `{inp.depth_key}`)" if inp.depth_key else ""}, frame: `{settings.frame}`.
- camera intrinsics of `{inp.camera}`: {calib}.
- all settings (`features["{KEYPOINTS}"]["info"]["{INFO_PIPELINE}"]`):

```json
{json.dumps(asdict(settings), indent=2, sort_keys=True)}
```

- {"Points only: video/image columns of the source were dropped." if cfg.output.points_only else
   "All columns of the source are kept."}
- {info.get("total_episodes")} episodes, {info.get("total_frames")} frames, {info.get("fps")} fps.

Train a point policy: `lerobot-train --dataset.repo_id={cfg.output.repo_id} --policy.type=p3po`.
"""
    (root / "README.md").write_text(text)


def record_calibration(root: Path, inp: Inputs) -> None:
    """Intrinsics given by --intrinsics go into the output's camera features' info (where our sims
    write them), so the output carries its calibration to whoever reads it next."""
    if inp.intrinsics_source != "--intrinsics" and set(inp.intrinsics) <= {inp.camera}:
        return
    path = root / "meta" / "info.json"
    out = json.loads(path.read_text())
    for cam, k in inp.intrinsics.items():
        info = out["features"].get(cam, {}).get("info")
        if cam in out["features"] and calibration.INFO_KEY not in (info or {}):
            out["features"][cam]["info"] = (info or {}) | {calibration.INFO_KEY: k.round(6).tolist()}
    path.write_text(json.dumps(out, indent=4))


def propagate(cfg: PropagateConfig) -> Path:
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    inp = check_inputs(cfg, dst_may_exist=cfg.push_to_hub)
    src, dst, info, ann, settings, camera = inp.src, inp.dst, inp.info, inp.ann, inp.settings, inp.camera
    key = run_key(inp)
    if dst.exists():  # only with --push_to_hub: a finished run whose push failed is pushed again
        done = dst / "p3po" / "run_key.txt"
        if not done.is_file() or done.read_text().strip() != key:
            raise P3POError(f"{dst} already exists and was made from other inputs or flags: choose another "
                            "--output.root or delete it")
        print(f"{dst} is already propagated with these inputs and flags: pushing it")
        hub.push(dst, cfg.output.repo_id, cfg.private)
        return dst
    # The backends load (and fail, e.g. a deep model without weights) before anything is written.
    pipe = MultiCameraPipeline(ann, settings)
    partial = dst.with_name(dst.name + PARTIAL_SUFFIX)
    cache = partial / "episodes"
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
    k = inp.intrinsics.get(camera)
    ks = {c: inp.intrinsics.get(src_cam) for c, src_cam in inp.sources.items()}

    def episode_frames_by_camera(ep: int) -> tuple[dict, dict]:
        got = {c: episode_frames(ds, ep, src_cam, inp.depth_keys[c]) for c, src_cam in inp.sources.items()}
        return {c: g[0] for c, g in got.items()}, {c: g[1] for c, g in got.items()}

    episodes = list(range(ds.meta.total_episodes))
    todo = [ep for ep in episodes if not (cache / f"episode_{ep:06d}.npz").is_file()]
    # One thread decodes the next episode while this one is tracked (decoding and OpenCV release the GIL).
    with ThreadPoolExecutor(1) as pool:
        frames_of = {}
        for i, ep in enumerate(tqdm(todo, desc="propagating", unit="ep", initial=len(episodes) - len(todo),
                                    total=len(episodes))):
            for nxt in todo[i:i + 2]:
                if nxt not in frames_of:
                    frames_of[nxt] = pool.submit(episode_frames_by_camera, nxt)
            rgb, depth = frames_of.pop(ep).result()
            res = propagate_episode(pipe, rgb, depth, ks, inp.extrinsics_of)
            out = cache / f"episode_{ep:06d}.npz"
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
    # Where things start in these episodes travels with the annotation (a policy's deployment reads it).
    ann = replace(ann, starts=starts_of(np.stack([per_ep[e]["keypoints_2d"][0] for e in episodes])))
    feats = keypoint_features(ann, settings, camera)
    if k is not None:  # what deployment needs to lift points the same way
        feats[KEYPOINTS]["info"] |= {calibration.INFO_KEY: k.round(6).tolist(),
                                     "intrinsics_source": inp.intrinsics_source}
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
    record_calibration(assembled, inp)
    ann.save(assembled / "p3po" / "annotation.json")  # a copy: the user's file is not rewritten
    write_card(assembled, cfg, inp, json.loads((assembled / "meta" / "info.json").read_text()), src_repo)
    (assembled / "p3po" / "run_key.txt").write_text(key + "\n")  # a finished output, for a re-run's push
    dst.parent.mkdir(parents=True, exist_ok=True)
    assembled.rename(dst)
    shutil.rmtree(partial)
    print(f"propagated {ann.num_points} points over {len(episodes)} episodes -> {dst}")
    if cfg.push_to_hub:
        hub.push(dst, cfg.output.repo_id, cfg.private)
    return dst


def main(argv: list[str] | None = None) -> int:
    # This command owns the process: our progress at INFO, LeRobot's per-episode chatter only from WARNING.
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("lerobot").setLevel(logging.WARNING)
    cfg = parse_flags(PropagateConfig, argv)
    propagate(cfg)
    return 0
