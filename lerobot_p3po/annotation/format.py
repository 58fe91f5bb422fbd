"""The one-frame annotation (paper §IV-A, "one-time point prescriptions").

A person clicks K points on one frame of one episode; the order of the points is the order in
which the policy sees them. The file is JSON (versioned) with the reference image saved as a PNG
beside it, so an annotation made on one dataset can be propagated onto another.

Several cameras (version 2): the points may lie on different cameras of that frame (`cameras`, one
camera key per point); each camera has its reference image (`<name>.<camera>.png` beside the JSON
for every camera but the first) and its size. Each camera's points are found and tracked on its own
stream (`for_camera`), and the policy sees them all, in annotation order. A one-camera annotation is
written as version 1, as before, and version-1 files load unchanged.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime as _dt
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lerobot_p3po.cameras import camera_name
from lerobot_p3po.errors import P3POError

ANNOTATION_VERSION = 2  # the newest this code reads; one camera is still written as 1


class AnnotationError(P3POError):
    """Bad annotation input; the message is one line that says what to do."""


def renumber_objects(ids: list | None) -> list[int] | None:
    """Object ids as 0..G-1 in order of first appearance ([5, 5, 2] -> [0, 0, 1]); None stays None."""
    if ids is None:
        return None
    first = list(dict.fromkeys(ids))
    return [first.index(o) for o in ids]


@dataclass
class Annotation:
    points: list[list[float]]  # K x [x, y] in OpenCV pixel convention (pixel centres at integers)
    labels: list[str]
    image_size: list[int]  # [height, width] of the reference image
    source_repo_id: str = ""
    episode: int = 0
    frame: int = 0
    camera: str = "observation.image"
    # optional: which object each point lies on (0..G-1). Points on one object are tracked and matched
    # together, points on different objects apart; None: grouped by pixel proximity (imaging.group_points)
    object_ids: list[int] | None = None
    landmarks: list[str] | None = None  # sim only: the ground-truth landmark each point came from
    # optional, measured from the annotated frame's depth (top_face.py): each point's place [s, t] on its
    # object's top face (a rectangle, each axis scaled to [-1, 1], the long side first) and that face's
    # aspect (short side / long side), or None for a point on no rectangular top face
    top_face: list[list[float] | None] | None = None
    # optional: true where those places are read in the rectangle's frame named after the world's axes
    # (the annotated frame's camera extrinsics; top_face.TopFace.world_turn): each episode's first frame
    # then names its corners the same way, whichever way the annotated object lay
    top_face_world: bool | None = None
    # optional, measured by `propagate` over the dataset's episodes (starts_of): each point's median
    # position [x, y] on the episodes' first frames and the RMS distance (px) of those positions from it:
    # where things start in the demonstrations, the classical correspondence's position prior when an
    # object's colour changed (then several coloured things may fit it alike)
    starts: list[list[float]] | None = None
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    version: int = ANNOTATION_VERSION
    image_file: str = ""  # PNG beside the JSON
    # Not serialised into the JSON: the reference frame itself (H, W, 3) uint8 RGB.
    image: np.ndarray | None = field(default=None, repr=False, compare=False)
    # Several cameras (version 2): the camera key of each point; None: every point is on `camera`.
    # `camera`, `image_size`, `image_file` and `image` are then the first point's camera's, and the
    # other cameras' are in these dicts, keyed by camera (`images`, RGB frames, is not serialised).
    cameras: list[str] | None = None
    image_sizes: dict[str, list[int]] = field(default_factory=dict)
    image_files: dict[str, str] = field(default_factory=dict)
    images: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def num_points(self) -> int:
        return len(self.points)

    @property
    def points_array(self) -> np.ndarray:
        return np.asarray(self.points, dtype=np.float32).reshape(-1, 2)

    # ---- cameras -----------------------------------------------------------------------------
    @property
    def point_cameras(self) -> list[str]:
        """The camera key of each point."""
        return list(self.cameras) if self.cameras else [self.camera] * self.num_points

    @property
    def camera_names(self) -> list[str]:
        """The cameras with points, in order of their first point."""
        return list(dict.fromkeys(self.point_cameras))

    @property
    def point_names(self) -> list[str]:
        """Each point's name in column names: its label, or `<camera>/<label>` with several cameras
        (`front/handle` for observation.images.front)."""
        if not self.cameras:
            return list(self.labels)
        return [f"{camera_name(c)}/{lab}" for c, lab in zip(self.cameras, self.labels, strict=True)]

    def indices_of(self, camera: str) -> list[int]:
        return [i for i, c in enumerate(self.point_cameras) if c == camera]

    def size_of(self, camera: str) -> list[int]:
        return list(self.image_size) if camera == self.camera else list(self.image_sizes[camera])

    def image_of(self, camera: str) -> np.ndarray | None:
        return self.image if camera == self.camera else self.images.get(camera)

    def for_camera(self, camera: str) -> Annotation:
        """The one-camera annotation of `camera`'s points (what its pipeline finds and tracks)."""
        idx = self.indices_of(camera)
        if not idx:
            raise AnnotationError(f"the annotation has no point on {camera}: its cameras are {self.camera_names}")
        ids = renumber_objects([self.object_ids[i] for i in idx]) if self.object_ids is not None else None
        return dataclasses.replace(
            self, points=[self.points[i] for i in idx], labels=[self.labels[i] for i in idx], camera=camera,
            image_size=self.size_of(camera), image=self.image_of(camera), object_ids=ids,
            landmarks=[self.landmarks[i] for i in idx] if self.landmarks else None,
            top_face=[self.top_face[i] for i in idx] if self.top_face else None,
            starts=[self.starts[i] for i in idx] if self.starts else None,
            image_file=self.image_file if camera == self.camera else self.image_files.get(camera, ""),
            cameras=None, image_sizes={}, image_files={}, images={},
        )

    def _validate_cameras(self) -> None:
        cams = self.cameras
        if not isinstance(cams, list) or not all(isinstance(c, str) and c for c in cams):
            raise AnnotationError(f"cameras must be a list of camera keys, one per point, got {cams!r}")
        if len(cams) != self.num_points:
            raise AnnotationError(f"{self.num_points} points but {len(cams)} cameras: give one camera per point")
        if not isinstance(self.image_sizes, dict) or not isinstance(self.image_files, dict):
            raise AnnotationError("image_sizes and image_files must map camera keys to values: re-save the annotation")
        if cams[0] != self.camera:
            raise AnnotationError(f"camera is {self.camera} but the first point is on {cams[0]}: they must agree")
        for c in dict.fromkeys(cams):
            if c == self.camera:
                continue
            size = self.image_sizes.get(c)
            if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int and v > 0 for v in size)):
                raise AnnotationError(f"no image size [height, width] for camera {c} in image_sizes: "
                                      "re-save the annotation with `lerobot-p3po annotate`")
            img = self.images.get(c)
            if img is not None and list(img.shape[:2]) != size:
                raise AnnotationError(f"{c}'s reference image is {img.shape[1]}x{img.shape[0]} but image_sizes "
                                      f"says {size[1]}x{size[0]}")

    def validate(self) -> Annotation:
        try:  # a hand-edited file may hold anything
            pts = np.asarray(self.points, dtype=np.float32)
            h, w = (int(v) for v in self.image_size)
        except (TypeError, ValueError):
            pts = None
        if pts is not None and pts.size == 0:
            raise AnnotationError("the annotation has no points: click at least one point (or pass --points)")
        if pts is None or pts.ndim != 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
            raise AnnotationError(f"points must be [x, y] pairs of finite numbers and image_size [height, width], "
                                  f"got {self.points} and {self.image_size}: re-save with `lerobot-p3po annotate`")
        if not isinstance(self.labels, list) or not all(isinstance(s, str) for s in self.labels):
            raise AnnotationError(f"labels must be a list of names, got {self.labels!r}")
        if len(self.labels) != self.num_points:
            raise AnnotationError(
                f"{self.num_points} points but {len(self.labels)} labels: give one label per point"
            )
        if self.cameras is not None:
            self._validate_cameras()
            if set(self.cameras) == {self.camera}:
                self.cameras = None  # one camera after all: written as version 1
        named = list(zip(self.point_cameras, self.labels, strict=True))  # a label may recur on another camera
        if len(set(named)) != len(named):
            raise AnnotationError(f"labels must be unique on each camera, got {self.labels}: rename the duplicates")
        ids = self.object_ids
        if ids is not None:
            if not isinstance(ids, list) or not all(type(o) is int and o >= 0 for o in ids):  # no bools/floats
                raise AnnotationError(f"object_ids must be a list of non-negative integers, one per point, "
                                      f"got {ids!r}")
            if len(ids) != self.num_points:
                raise AnnotationError(
                    f"{self.num_points} points but {len(ids)} object_ids: give one object id per point"
                )
        faces = self.top_face
        if faces is not None and (not isinstance(faces, list) or len(faces) != self.num_points or not all(
                f is None or (isinstance(f, list) and len(f) == 3 and all(isinstance(v, int | float) for v in f))
                for f in faces)):
            raise AnnotationError(f"top_face must hold one [s, t, aspect] or null per point, got {faces!r}: "
                                  "re-save the annotation with `lerobot-p3po annotate`")
        if self.top_face_world is not None and (not isinstance(self.top_face_world, bool) or faces is None):
            raise AnnotationError(f"top_face_world must be true or false beside top_face, got {self.top_face_world!r}: "
                                  "re-save the annotation with `lerobot-p3po annotate`")
        starts = self.starts
        if starts is not None and (not isinstance(starts, list) or len(starts) != self.num_points or not all(
                isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) and np.isfinite(x) for x in v)
                and v[2] >= 0 for v in starts)):
            raise AnnotationError(f"starts must hold one [x, y, spread >= 0] per point, got {starts!r}: "
                                  "re-run `lerobot-p3po propagate`, which measures them")
        cams = np.asarray(self.point_cameras)
        hw = np.asarray([self.size_of(c) for c in cams], np.float32).reshape(-1, 2)
        outside = (pts[:, 0] < 0) | (pts[:, 0] > hw[:, 1] - 1) | (pts[:, 1] < 0) | (pts[:, 1] > hw[:, 0] - 1)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            where = f" of {cams[i]}" if self.cameras else ""
            raise AnnotationError(
                f"point {i} ({self.labels[i]}) at {pts[i].tolist()} is outside the {int(hw[i, 1])}x{int(hw[i, 0])} "
                f"image{where}: move it inside the frame"
            )
        # Only points on one camera can be the same pixel.
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
        d[cams[:, None] != cams[None]] = 1e9
        if (d < 1.0).any():
            i, j = np.argwhere(d < 1.0)[0]
            raise AnnotationError(
                f"points {i} ({self.labels[i]}) and {j} ({self.labels[j]}) are the same pixel: remove one"
            )
        if self.image is not None and tuple(self.image.shape[:2]) != (h, w):
            raise AnnotationError(
                f"reference image is {self.image.shape[1]}x{self.image.shape[0]} but image_size says {w}x{h}"
            )
        return self

    def check_image_size(self, height: int, width: int, what: str = "the dataset") -> None:
        if [int(height), int(width)] != list(self.image_size):
            raise AnnotationError(
                f"the annotation was made at {self.image_size[1]}x{self.image_size[0]} px but {what} is "
                f"{width}x{height}: annotate a frame of that size (lerobot-p3po annotate)"
            )

    # ---- (de)serialisation -------------------------------------------------------------------
    def to_dict(self, with_image: bool = False) -> dict:
        d = asdict(dataclasses.replace(self, image=None, images={}))
        d.pop("image")
        d.pop("images")
        if self.cameras is None:  # one camera: the version-1 file, readable by older releases
            for key in ("cameras", "image_sizes", "image_files"):
                d.pop(key)
        for key in ("top_face", "top_face_world", "starts"):  # optional: the file older releases read
            if d[key] is None:
                d.pop(key)
        d["version"] = 1 if self.cameras is None else ANNOTATION_VERSION
        if with_image and self.image is not None:
            d["image_png_base64"] = _png_base64(self.image)
        if with_image and self.cameras is not None and self.images:
            d["images_png_base64"] = {c: _png_base64(img) for c, img in self.images.items()}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Annotation:
        if not isinstance(d, dict) or not {"points", "labels", "image_size"} <= set(d):
            raise AnnotationError("not a P3-PO annotation (it needs points, labels and image_size): "
                                  "make one with `lerobot-p3po annotate`")
        d = dict(d)
        if not isinstance(d.get("version", 1), int):
            raise AnnotationError(f"annotation version {d['version']!r} is not a number: re-save it")
        if d.get("version", 1) > ANNOTATION_VERSION:
            raise AnnotationError(
                f"annotation version {d['version']} is newer than this lerobot-p3po understands "
                f"({ANNOTATION_VERSION}): upgrade lerobot_policy_p3po"
            )
        png = d.pop("image_png_base64", None)
        pngs = d.pop("images_png_base64", None) or {}
        known = {f for f in cls.__dataclass_fields__ if f not in ("image", "images")}
        unknown = set(d) - known
        if unknown:
            raise AnnotationError(f"unknown annotation fields {sorted(unknown)}: is this a P3-PO annotation?")
        ann = cls(**d)
        if png is not None:
            ann.image = _decode_png(png)
        if not isinstance(pngs, dict):
            raise AnnotationError("images_png_base64 must map cameras to PNGs: re-run the command that wrote it")
        ann.images = {c: _decode_png(v) for c, v in pngs.items()}
        return ann

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        self.validate()
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.image is not None:
            self.image_file = path.with_suffix(".png").name
            cv2.imwrite(str(path.with_suffix(".png")), cv2.cvtColor(self.image, cv2.COLOR_RGB2BGR))
        for camera, img in (self.images.items() if self.cameras else ()):  # one PNG per other camera
            png = path.with_suffix(f".{camera_name(camera)}.png")
            self.image_files[camera] = png.name
            cv2.imwrite(str(png), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=2) + "\n")
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Annotation:
        path = Path(path)
        if not path.is_file():
            raise AnnotationError(f"annotation file {path} does not exist: create it with `lerobot-p3po annotate`")
        try:
            d = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise AnnotationError(f"{path} is not valid JSON ({e}): re-save it with `lerobot-p3po annotate`") from None
        ann = cls.from_dict(d)
        if ann.image_file:
            ann.image = _read_png(path, ann.image_file)
        ann.images = {c: _read_png(path, f) for c, f in ann.image_files.items()}
        return ann.validate()


def _png_base64(rgb: np.ndarray) -> str:
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return base64.b64encode(png.tobytes()).decode()


def _decode_png(text: str) -> np.ndarray:
    try:
        bgr = cv2.imdecode(np.frombuffer(base64.b64decode(text), np.uint8), cv2.IMREAD_COLOR)
    except (ValueError, TypeError):  # not base64 at all
        bgr = None
    if bgr is None:
        raise AnnotationError("the annotation's embedded reference image is not a PNG: re-run the command "
                              "that wrote it")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _read_png(json_path: Path, name: str) -> np.ndarray:
    img_path = json_path.parent / name
    if not img_path.is_file():
        raise AnnotationError(f"reference image {img_path} is missing: keep the PNG next to {json_path.name}")
    bgr = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise AnnotationError(f"reference image {img_path} is not a readable image: re-save the annotation")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
