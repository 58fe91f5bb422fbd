"""The one-frame annotation (paper §IV-A, "one-time point prescriptions").

A person clicks K points on one frame of one episode; the order of the points is the order in
which the policy sees them. The file is JSON (versioned) with the reference image saved as a PNG
beside it, so an annotation made on one dataset can be propagated onto another.
"""

from __future__ import annotations

import base64
import datetime as _dt
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from lerobot_p3po.errors import P3POError

ANNOTATION_VERSION = 1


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
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    version: int = ANNOTATION_VERSION
    image_file: str = ""  # PNG beside the JSON
    # Not serialised into the JSON: the reference frame itself (H, W, 3) uint8 RGB.
    image: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def num_points(self) -> int:
        return len(self.points)

    @property
    def points_array(self) -> np.ndarray:
        return np.asarray(self.points, dtype=np.float32).reshape(-1, 2)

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
        if len(set(self.labels)) != len(self.labels):
            raise AnnotationError(f"labels must be unique, got {self.labels}: rename the duplicates")
        ids = self.object_ids
        if ids is not None:
            if not isinstance(ids, list) or not all(type(o) is int and o >= 0 for o in ids):  # no bools/floats
                raise AnnotationError(f"object_ids must be a list of non-negative integers, one per point, "
                                      f"got {ids!r}")
            if len(ids) != self.num_points:
                raise AnnotationError(
                    f"{self.num_points} points but {len(ids)} object_ids: give one object id per point"
                )
        outside = (pts[:, 0] < 0) | (pts[:, 0] > w - 1) | (pts[:, 1] < 0) | (pts[:, 1] > h - 1)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise AnnotationError(
                f"point {i} ({self.labels[i]}) at {pts[i].tolist()} is outside the {w}x{h} image: "
                "move it inside the frame"
            )
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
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
        d = asdict(self)
        d.pop("image")
        if with_image and self.image is not None:
            ok, png = cv2.imencode(".png", cv2.cvtColor(self.image, cv2.COLOR_RGB2BGR))
            assert ok
            d["image_png_base64"] = base64.b64encode(png.tobytes()).decode()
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
        known = {f for f in cls.__dataclass_fields__ if f != "image"}
        unknown = set(d) - known
        if unknown:
            raise AnnotationError(f"unknown annotation fields {sorted(unknown)}: is this a P3-PO annotation?")
        ann = cls(**d)
        if png is not None:
            try:
                bgr = cv2.imdecode(np.frombuffer(base64.b64decode(png), np.uint8), cv2.IMREAD_COLOR)
            except (ValueError, TypeError):  # not base64 at all
                bgr = None
            if bgr is None:
                raise AnnotationError("the annotation's embedded reference image is not a PNG: re-run the command "
                                      "that wrote it")
            ann.image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return ann

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        self.validate()
        path.parent.mkdir(parents=True, exist_ok=True)
        if self.image is not None:
            self.image_file = path.with_suffix(".png").name
            cv2.imwrite(str(path.with_suffix(".png")), cv2.cvtColor(self.image, cv2.COLOR_RGB2BGR))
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
            img_path = path.parent / ann.image_file
            if not img_path.is_file():
                raise AnnotationError(
                    f"reference image {img_path} is missing: keep the PNG next to {path.name}"
                )
            bgr = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
            if bgr is None:
                raise AnnotationError(f"reference image {img_path} is not a readable image: re-save the annotation")
            ann.image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return ann.validate()
