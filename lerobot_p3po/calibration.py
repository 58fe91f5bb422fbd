"""Camera intrinsics for datasets that carry none (most real recordings: LeRobot has no slot for
them yet), given on the command line as `--intrinsics=`:

  fx,fy,cx,cy        four numbers (pixels, OpenCV convention) for the one camera being propagated
  PATH.json          a file mapping camera keys to 3x3 matrices K (rows; a flat row-major list of 9
                     numbers is read too), e.g.
                     {"observation.images.front": [[615.0, 0, 320.0], [0, 615.0, 240.0], [0, 0, 1]],
                      "observation.images.wrist": [[430.0, 0, 320.0], [0, 430.0, 240.0], [0, 0, 1]]}

K is for the images as stored in the dataset (their width and height), distortion ignored. Where a
camera's feature info has `camera_intrinsics` (our sims write them there), that is used unless
--intrinsics names the camera.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lerobot_p3po.errors import P3POError

INFO_KEY = "camera_intrinsics"  # the key in a camera feature's info, as our sim recorder writes it
EXTRINSICS_KEY = "camera_extrinsics"  # ... and its world_from_camera transform


def _matrix(value, where: str) -> np.ndarray:
    try:
        k = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        k = None
    if k is None or k.size != 9 or not np.isfinite(k).all():
        raise P3POError(f"{where} is not a 3x3 intrinsics matrix ({json.dumps(value)[:80]}): give "
                        "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    return k.reshape(3, 3)


def parse_intrinsics(value: str) -> dict[str | None, np.ndarray]:
    """--intrinsics as {camera key: K}; the key None stands for 'the camera being propagated'."""
    value = value.strip()
    parts = value.split(",")
    if len(parts) > 1:  # fx,fy,cx,cy
        try:
            fx, fy, cx, cy = (float(p) for p in parts)
        except ValueError:
            raise P3POError(f"--intrinsics={value} is not fx,fy,cx,cy (four numbers, pixels) nor a JSON file "
                            "mapping camera keys to 3x3 matrices") from None
        return {None: np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)}
    path = Path(value).expanduser()
    if not path.is_file():
        raise P3POError(f"--intrinsics={value}: no such file; give fx,fy,cx,cy or a JSON file mapping camera keys "
                        "to 3x3 matrices")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise P3POError(f"--intrinsics={value} is not readable JSON ({e}): fix the file") from None
    if not isinstance(data, dict) or not data:
        raise P3POError(f"--intrinsics={value} must map camera keys to 3x3 matrices, e.g. "
                        '{"observation.images.front": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}')
    return {str(cam): _matrix(k, f"--intrinsics {path.name}['{cam}']") for cam, k in data.items()}


def check_matrix(k: np.ndarray, camera: str, height: int, width: int) -> np.ndarray:
    """A pinhole K for a width x height image, or a one-line error saying what is off."""
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 1e-9:
        raise P3POError(f"the intrinsics of {camera} are not a pinhole matrix (last row {k[2].tolist()}, "
                        "expected [0, 0, 1]): give [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    if fx <= 0 or fy <= 0:
        raise P3POError(f"the intrinsics of {camera} have a focal length <= 0 (fx={fx:g}, fy={fy:g}): "
                        "give focal lengths in pixels")
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise P3POError(f"the intrinsics of {camera} put the principal point ({cx:g}, {cy:g}) outside its "
                        f"{width}x{height} images: were they calibrated at another resolution?")
    return k


def resolve_intrinsics(features: dict, camera: str, flag: str | None) -> tuple[dict[str, np.ndarray], str]:
    """Intrinsics per camera key (checked against each camera's image size) and where the propagated
    camera's came from ('--intrinsics', 'dataset info' or '' when it has none)."""
    cams = {k: f for k, f in features.items() if f["dtype"] in ("video", "image")}
    given = parse_intrinsics(flag) if flag else {}
    if None in given:
        given = {camera: given.pop(None)}
    unknown = [c for c in given if c not in cams]
    if unknown:
        raise P3POError(f"--intrinsics names {', '.join(unknown)}, which the dataset lacks (cameras: "
                        f"{', '.join(cams)}): use the dataset's camera keys")
    out = {}
    for cam in (camera, *given):  # the propagated camera and the ones named (other cameras' info is not read)
        feat = cams[cam]
        k = given.get(cam)
        if k is None and INFO_KEY in (feat.get("info") or {}):
            k = _matrix(feat["info"][INFO_KEY], f"{cam}'s info['{INFO_KEY}']")
        if k is not None:
            out[cam] = check_matrix(k, cam, int(feat["shape"][0]), int(feat["shape"][1]))
    source = "--intrinsics" if camera in given else ("dataset info" if camera in out else "")
    return out, source


def dataset_extrinsics(features: dict, camera: str, fix: str) -> np.ndarray | None:
    """The camera's world_from_camera (4x4) from its feature info, None where the recording gave none;
    a one-line error ending in `fix` (what to do) when it is no rigid transform."""
    info = (features.get(camera) or {}).get("info") or {}
    if EXTRINSICS_KEY not in info:
        return None
    t = np.asarray(info[EXTRINSICS_KEY], np.float64).reshape(4, 4)
    r = t[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-3) or np.linalg.det(r) < 0:
        raise P3POError(f"{camera}'s {EXTRINSICS_KEY} is not a rigid world_from_camera transform (rotation "
                        f"{r.round(3).tolist()}): {fix}")
    return t
