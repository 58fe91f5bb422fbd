"""Decoding the frames of one episode of a LeRobotDataset: the one place P3-PO reads pixels and
depth from a dataset (annotate, propagate and visualize all come here).

Colour videos are decoded in one forward pass with PyAV (the frames an episode needs, in order,
straight to RGB: ~2 ms a frame at 640x480 here, where LeRobot's decoder by timestamps took ~20 ms
with its stacking and conversions), checked frame by frame against the timestamps LeRobot would
query, and handed to LeRobot's own decoder whenever they do not line up. Native depth maps
(`is_depth_map`) are decoded by LeRobot and dequantised with its depth codec to metres; image
columns are read as stored.
"""

from __future__ import annotations

import numpy as np
import torch


def episode_bounds(ds, episode: int) -> tuple[int, int]:
    """Absolute [from, to) row range of an episode."""
    row = ds.meta.episodes[episode]
    return int(row["dataset_from_index"]), int(row["dataset_to_index"])


def _relative(ds, rows: list[int]) -> list[int]:
    """Absolute row indices -> indices into a (possibly episode-filtered) dataset."""
    to_rel = ds.absolute_to_relative_idx
    return rows if to_rel is None else [to_rel[i] for i in rows]


def _timestamps(ds, rows: list[int]) -> list[float]:
    return [float(t) for t in np.asarray(ds.hf_dataset.select(_relative(ds, rows)).with_format("numpy")["timestamp"])]


def _decode(ds, episode: int, key: str, rows: list[int], is_depth: bool):
    from lerobot.datasets.video_utils import decode_video_frames

    t0 = ds.meta.episodes[episode][f"videos/{key}/from_timestamp"]
    path = ds.root / ds.meta.get_video_file_path(episode, key)
    return decode_video_frames(path, [t0 + t for t in _timestamps(ds, rows)], ds.tolerance_s,
                               getattr(ds, "_video_backend", None), return_uint8=not is_depth, is_depth=is_depth)


def _decode_forward(path, want: list[float], tolerance_s: float) -> np.ndarray | None:
    """RGB (T, H, W, 3) uint8 of the frames at increasing timestamps `want` (seconds in the file),
    decoded from the keyframe before the first; None when a frame is not where it should be."""
    import av

    if not want or any(b <= a for a, b in zip(want, want[1:], strict=False)):
        return None
    out, i = None, 0
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"  # ffmpeg's own frame threads
        container.seek(max(int((want[0] - tolerance_s) / stream.time_base), 0), stream=stream, backward=True)
        for f in container.decode(stream):
            if f.time is None or f.time < want[i] - tolerance_s:
                continue  # before the episode, or between the frames asked for
            if abs(f.time - want[i]) >= tolerance_s:
                return None  # a frame missing (or shifted): LeRobot's decoder decides what to give
            img = f.to_ndarray(format="rgb24")
            if out is None:
                out = np.empty((len(want), *img.shape), np.uint8)
            out[i] = img
            i += 1
            if i == len(want):
                return out
    return None


def _rgb_video(ds, episode: int, key: str, rows: list[int]) -> np.ndarray:
    t0 = ds.meta.episodes[episode][f"videos/{key}/from_timestamp"]
    want = [t0 + t for t in _timestamps(ds, rows)]
    got = _decode_forward(ds.root / ds.meta.get_video_file_path(episode, key), want, ds.tolerance_s)
    return got if got is not None else _to_uint8_hwc(_decode(ds, episode, key, rows, False))


def _to_uint8_hwc(a) -> np.ndarray:
    a = a.numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
    if a.ndim == 4 and a.shape[1] in (1, 3):
        a = a.transpose(0, 2, 3, 1)
    if a.dtype != np.uint8:
        a = (a * 255).round().clip(0, 255).astype(np.uint8)
    return np.ascontiguousarray(a[..., :3])


def episode_frames(ds, episode: int, camera: str, depth_key: str | None = None,
                   frames: list[int] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """RGB (T, H, W, 3) uint8 and depth (T, H, W) float32 metres (None without `depth_key`) of an
    episode's frames (all of them, or the given frame indices)."""
    lo, hi = episode_bounds(ds, episode)
    rows = list(range(lo, hi)) if frames is None else [lo + int(f) for f in frames]
    meta = ds.meta
    if camera in meta.video_keys:
        rgb = _rgb_video(ds, episode, camera, rows)
    else:
        rgb = _to_uint8_hwc(torch.stack([ds[i][camera] for i in _relative(ds, rows)]))
    if depth_key is None:
        return rgb, None
    if depth_key in meta.video_keys:
        from lerobot.configs.video import DepthEncoderConfig
        from lerobot.datasets.depth_utils import dequantize_depth

        enc = DepthEncoderConfig.from_video_info(meta.features[depth_key].get("info"))
        d = dequantize_depth(_decode(ds, episode, depth_key, rows, True), depth_min=enc.depth_min,
                             depth_max=enc.depth_max, shift=enc.shift, use_log=enc.use_log, output_unit="m")
        d = d.numpy() if isinstance(d, torch.Tensor) else np.asarray(d)
    else:
        d = np.stack([np.asarray(ds[i][depth_key], np.float32) for i in _relative(ds, rows)])
        unit = (meta.features[depth_key].get("info") or {}).get("depth_unit", "m")
        if unit == "mm" or ds.depth_output_unit == "mm":
            d = d / 1000.0
    return rgb, d.reshape(len(rgb), *rgb.shape[1:3]).astype(np.float32)


def _is_depth_map(feat: dict) -> bool:
    info = feat.get("info") or {}
    return bool(info.get("is_depth_map") or info.get("video.is_depth_map"))


def find_depth_key(features: dict, camera: str, given: str | None = None) -> str:
    """The depth column for `camera`: `given` (--depth_key), else by convention, in this order:
    `<camera>_depth` (LeRobot's robots name a RealSense's depth stream so), `observation.depth` (our
    sims), the one feature flagged `is_depth_map` (LeRobot's flag for native depth maps)."""
    from lerobot_p3po.errors import P3POError

    shape = list(features[camera]["shape"][:2])
    if given:
        if given not in features:
            raise P3POError(f"--depth_key={given} is not a column of the dataset: pass one of "
                            f"{', '.join(k for k, f in features.items() if _is_depth_map(f)) or '(no depth maps)'}")
        key = given
    else:
        flagged = [k for k, f in features.items() if _is_depth_map(f)]
        named = [k for k in (f"{camera}_depth", "observation.depth") if k in features]
        if named:
            key = named[0]
        elif len(flagged) == 1:
            key = flagged[0]
        elif flagged:
            raise P3POError(f"the dataset has several depth maps ({', '.join(flagged)}): pass --depth_key= the one "
                            f"aligned with {camera}")
        else:
            raise P3POError(f"--depth=dataset but the dataset has no depth column (no {camera}_depth, "
                            "observation.depth or is_depth_map feature): use --depth=depth_anything or "
                            "--depth=none (or --depth_key=KEY)")
    if list(features[key]["shape"][:2]) != shape:
        raise P3POError(f"the depth {key} is {features[key]['shape'][1]}x{features[key]['shape'][0]} but {camera} is "
                        f"{shape[1]}x{shape[0]}: pass --depth_key= a depth map of the camera's size")
    return key
