"""`lerobot-p3po annotate`: click K points on ONE frame of ONE demonstration (paper §IV-A).

    lerobot-p3po annotate --dataset.repo_id=local/xarm_lift --dataset.root=DIR \
        [--episode=0 --frame=0 --camera=observation.image] --output=annotation.json

reads that frame and serves a page on 127.0.0.1 (the URL is printed; a browser opens when one
can). When the dataset has several colour cameras the page offers them all (`--camera` first;
`--cameras='[a,b]'` offers those): its camera menu (or C) switches the image, each camera's points
are drawn on its own image, and Save writes every camera's points in one annotation. Click adds a
point, drag moves it, Delete removes the selected one, labels are editable,
N starts a new object (a point joins the previous point's object; each row's menu moves it), Ctrl+Z
undoes, Save validates and writes the annotation, and the command exits. Points on one object are
tracked together, points on different objects apart; with one object only, the annotation leaves
object_ids out and the pipeline groups points by proximity.

Without a person:
    --points='[[x, y], ...]' [--labels='["handle", "lid"]']   the given pixels
        [--object_ids='[0, 0, 1]']                            and which object each lies on
    --from_landmarks=object_top_center,left_fingertip         (sim) the ground-truth projections of
                                                              the frame's observation.landmarks_px
    --cameras='[front, front, side]'                          with either: the camera of each point
                                                              (keys, or names of observation.images.*)

Points are in the frame's own pixels, OpenCV convention: pixel centres at integer coordinates.
The annotation JSON records the source (repo_id, episode, frame, camera) and the reference
frame is saved as a PNG beside it (see lerobot_p3po.annotation).
"""

from __future__ import annotations

import ast
import json
import logging
import os
import sys
import threading
import time
import webbrowser
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from lerobot_p3po.annotation.format import Annotation, AnnotationError, renumber_objects
from lerobot_p3po.cameras import OBS_IMAGES, keys_of
from lerobot_p3po.errors import P3POError, parse_flags

log = logging.getLogger("lerobot_p3po.annotation.page")
WEB_FILES = {  # what the page server may send: name -> content type
    "annotate.html": "text/html; charset=utf-8",
    "annotate.js": "text/javascript; charset=utf-8",
    "annotate.css": "text/css; charset=utf-8",
}


@dataclass
class DatasetSourceConfig:
    repo_id: str = ""  # the dataset to annotate, e.g. local/xarm_lift
    root: str | None = None  # its folder on disk; default: outputs/datasets/<repo_id>


@dataclass
class AnnotateConfig:
    """Click K points on one frame (a local page), or give them with --points / --from_landmarks."""

    dataset: DatasetSourceConfig = field(default_factory=DatasetSourceConfig)
    episode: int = 0  # episode index of the reference demonstration
    frame: int = 0  # frame index inside that episode
    camera: str | None = None  # the camera key to annotate (the page's first); None: observation.image, else
    # the dataset's first colour camera
    # With --points / --from_landmarks: the camera of each point (JSON list of keys or camera names);
    # on the page: the cameras it offers (default: every colour camera of the dataset, --camera first).
    cameras: str | None = None
    output: str = "annotation.json"  # the annotation file; the reference PNG is written beside it
    points: str | None = None  # JSON [[x, y], ...]: write the annotation without the page
    labels: str | None = None  # JSON list or comma-separated names, one per point (default p0, p1, ...)
    object_ids: str | None = None  # JSON [0, 0, 1] or 0,0,1: the object each --points point lies on
    from_landmarks: str | None = None  # sim: comma-separated landmark names, ground truth as clicks
    host: str = "127.0.0.1"  # the page server listens here only
    port: int = 0  # 0: any free port
    open_browser: bool = True  # open the page in the default browser when there is a display
    timeout_s: float = 0.0  # give up (without writing) after this many seconds; 0: wait for Save


# ---- reading the reference frame ------------------------------------------------------------------


@dataclass
class Frame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    repo_id: str
    episode: int
    frame: int
    camera: str
    row: dict  # the frame's non-visual columns (numpy), e.g. observation.landmarks_px
    features: dict  # the dataset's feature descriptions
    colour_cameras: list[str] = field(default_factory=list)  # the dataset's colour camera keys
    depth: np.ndarray | None = None  # (H, W) metres, where the dataset has this camera's depth and intrinsics
    intrinsics: np.ndarray | None = None  # (3, 3)


def dataset_meta(repo_id: str, root: str | None):
    """(folder, LeRobotDatasetMetadata) of a dataset found as LeRobot finds it (dataset.source: the
    root, LeRobot's local folder or Hub cache); one-line errors when there is none."""
    from lerobot_p3po.dataset.source import locate_dataset

    if not repo_id:
        raise P3POError("no dataset given: pass --dataset.repo_id=... (and --dataset.root=DIR for a folder)")
    path = locate_dataset(repo_id, root)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a dataset on disk needs no Hub
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return path, LeRobotDatasetMetadata(repo_id, root=path)


def colour_cameras(meta) -> list[str]:
    return [k for k in meta.camera_keys if k not in meta.depth_keys]


def read_frame(repo_id: str, root: str | None, episode: int, frame: int, camera: str) -> Frame:
    """Decode one camera of one frame of a LeRobotDataset v3 on disk (offline)."""
    path, meta = dataset_meta(repo_id, root)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not 0 <= episode < meta.total_episodes:
        raise P3POError(
            f"episode {episode} is out of range: {repo_id} has {meta.total_episodes} episodes "
            f"(0..{meta.total_episodes - 1})"
        )
    colour_cams = colour_cameras(meta)
    if camera not in meta.camera_keys:
        raise P3POError(
            f"camera '{camera}' is not in {repo_id}: pass --camera= one of {', '.join(colour_cams) or '(none)'}"
        )
    if camera in meta.depth_keys:
        raise P3POError(
            f"'{camera}' is a depth map: annotate a colour camera ({', '.join(colour_cams) or 'none found'})"
        )
    length = int(meta.episodes[episode]["length"])
    if not 0 <= frame < length:
        raise P3POError(f"frame {frame} is out of range: episode {episode} has {length} frames (0..{length - 1})")

    ds = LeRobotDataset(repo_id, root=path, episodes=[episode])
    rows = ds.hf_dataset
    start = next(i for i, e in enumerate(rows["episode_index"]) if int(e) == episode)
    visual = set(meta.camera_keys)
    scalar_cols = [c for c in rows.column_names if c not in visual]
    row = {k: np.asarray(v) for k, v in rows.select_columns(scalar_cols)[start + frame].items()}
    if int(row["frame_index"]) != frame:
        raise P3POError(f"episode {episode} of {repo_id} is not stored in frame order: re-record it")

    from lerobot_p3po.dataset.frames import episode_frames

    image = episode_frames(ds, episode, camera, frames=[frame])[0][0]  # this camera, this frame only
    depth, k = _depth_of(ds, episode, frame, camera)
    return Frame(image, repo_id, episode, frame, camera, row, dict(meta.features), colour_cams, depth, k)


def _depth_of(ds, episode: int, frame: int, camera: str) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The frame's depth (metres) and the camera's intrinsics, or (None, None) where the dataset lacks
    either: the annotation's top faces are measured from them (top_face.py)."""
    from lerobot_p3po.calibration import resolve_intrinsics
    from lerobot_p3po.dataset.frames import episode_frames, find_depth_key

    try:
        key = find_depth_key(ds.meta.features, camera)
        k = resolve_intrinsics(ds.meta.features, camera, None)[0].get(camera)
    except P3POError:
        return None, None
    if k is None:
        return None, None
    return episode_frames(ds, episode, camera, key, frames=[frame])[1][0], k


def read_frames(repo_id: str, root: str | None, episode: int, frame: int, cameras: list[str]) -> dict[str, Frame]:
    """The same frame from each camera, keyed by camera (in the order given)."""
    return {c: read_frame(repo_id, root, episode, frame, c) for c in dict.fromkeys(cameras)}


def parse_cameras(text: str, available: list[str]) -> list[str]:
    """--cameras: camera keys or names (`front` for observation.images.front), each one of `available`."""
    text = text.strip()
    try:
        names = literal(text) if text.startswith("[") else [s.strip() for s in text.split(",")]
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):  # bare names: [front, side]
        names = [s.strip() for s in text.strip("[]").split(",")] if text.endswith("]") else None
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n.strip() for n in names):
        raise P3POError(f"--cameras must be a list of camera keys like '[observation.images.front]', got {text!r}")
    keys = []
    for n in (n.strip() for n in names):
        key = n if n in available else OBS_IMAGES + n
        if key not in available:
            raise P3POError(f"camera '{n}' is not in the dataset: use one of {', '.join(available) or '(none)'}")
        keys.append(key)
    return keys


# ---- the three ways to get points -----------------------------------------------------------------


def literal(text: str):
    """A JSON/Python literal. draccus hands list-looking flags over as str(list): "['a', 'b']"."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return ast.literal_eval(text.strip())


def parse_points(text: str) -> list[list[float]]:
    try:
        arr = np.asarray(literal(text), dtype=np.float64)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        raise P3POError(f"--points must be JSON like '[[x0, y0], [x1, y1]]', got {text!r}") from None
    if arr.ndim != 2 or arr.shape[1] != 2 or not np.isfinite(arr).all():
        raise P3POError(f"--points must be a list of [x, y] pairs of finite numbers, got {text!r}")
    return arr.tolist()


def parse_labels(text: str) -> list[str]:
    text = text.strip()
    if text.startswith("["):
        try:
            labels = literal(text)
        except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
            raise P3POError(f"--labels must be a JSON list of strings or comma-separated, got {text!r}") from None
        if not isinstance(labels, list) or not all(isinstance(s, str) for s in labels):
            raise P3POError(f"--labels must be a list of strings, got {text!r}")
    else:
        labels = [s.strip() for s in text.split(",")]
    if any(not s for s in labels):
        raise P3POError(f"--labels has an empty label in {text!r}: give every point a name")
    return labels


def parse_object_ids(text: str) -> list[int]:
    text = text.strip()
    try:
        ids = literal(text) if text.startswith("[") else [int(s) for s in text.split(",")]
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        ids = None
    if not isinstance(ids, list) or not ids or not all(type(o) is int and o >= 0 for o in ids):
        raise P3POError(f"--object_ids must be a list of non-negative integers like '[0, 0, 1]', got {text!r}")
    return ids


def default_labels(n: int) -> list[str]:
    return [f"p{i}" for i in range(n)]


def landmark_points(frame: Frame, names_text: str, cameras: list[str] | None = None
                    ) -> tuple[list[list[float]], list[str], list[int] | None]:
    """The ground-truth projections of the named landmarks in this frame (a perfect click), their
    names, and which object each belongs to (the recorder's `landmark_objects`, when it wrote them:
    points on one object are tracked together, points on different objects apart). `cameras`: the
    camera of each landmark (its own landmark columns, lerobot_p3po.cameras); None: `frame.camera`."""
    wanted = [s.strip() for s in names_text.split(",") if s.strip()]
    if not wanted:
        return _camera_landmarks(frame, names_text, frame.camera)  # says which names there are
    if cameras is not None and len(cameras) != len(wanted):
        raise P3POError(f"--cameras has {len(cameras)} cameras but --from_landmarks names {len(wanted)} landmarks: "
                        "give one camera per landmark")
    cams = cameras or [frame.camera] * len(wanted)
    points, owners = [None] * len(wanted), [None] * len(wanted)
    for c in dict.fromkeys(cams):  # each camera's landmarks from its own columns
        idx = [i for i, x in enumerate(cams) if x == c]
        pts, _, ids = _camera_landmarks(frame, ",".join(wanted[i] for i in idx), c)
        for j, i in enumerate(idx):
            points[i], owners[i] = pts[j], None if ids is None else (c, ids[j])
    # An object seen by two cameras is two objects: each camera's points are tracked on its own stream.
    object_ids = None if None in owners else renumber_objects(owners)
    return points, wanted, object_ids


def _camera_landmarks(frame: Frame, names_text: str, camera: str):
    keys = keys_of(camera)
    landmarks_key, visible_key = keys.landmarks_px, keys.landmarks_visible
    feat = frame.features.get(landmarks_key)
    if feat is None or landmarks_key not in frame.row:
        raise P3POError(
            f"{frame.repo_id} has no {landmarks_key} column: --from_landmarks needs a sim dataset "
            "(lerobot-p3po record) with that camera; click the points instead"
        )
    cols = feat.get("names")
    if isinstance(cols, dict):  # {"axes": [...]} style
        cols = next(iter(cols.values()), None)
    cols = list(cols or [])
    available = [c[:-2] for c in cols if c.endswith(".u") and f"{c[:-2]}.v" in cols]
    wanted = [s.strip() for s in names_text.split(",") if s.strip()]
    if not wanted:
        raise P3POError(f"--from_landmarks is empty: name some of {', '.join(available)}")
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise P3POError(f"unknown landmark(s) {', '.join(unknown)}: choose from {', '.join(available)}")
    if len(set(wanted)) != len(wanted):
        raise P3POError(f"--from_landmarks names a landmark twice ({names_text}): name each once")
    values = np.asarray(frame.row[landmarks_key], dtype=np.float64).ravel()
    points = [[float(values[cols.index(f"{n}.u")]), float(values[cols.index(f"{n}.v")])] for n in wanted]
    vis_names = (frame.features.get(visible_key) or {}).get("names") or []
    if visible_key in frame.row and isinstance(vis_names, list):
        vis = np.asarray(frame.row[visible_key]).ravel()
        hidden = [n for n in wanted if n in vis_names and vis[vis_names.index(n)] < 0.5]
        if hidden:
            log.warning("landmark(s) %s are occluded in frame %d: a person could not click them", hidden, frame.frame)
    owners = (feat.get("info") or {}).get("landmark_objects")
    object_ids = None
    if isinstance(owners, list) and len(owners) == len(available):
        object_ids = renumber_objects([owners[available.index(n)] for n in wanted])
    return points, wanted, object_ids


def build_annotation(frame: Frame | dict[str, Frame], points: list[list[float]], labels: list[str],
                     landmarks: list[str] | None = None, object_ids: list[int] | None = None,
                     cameras: list[str] | None = None) -> Annotation:
    """The annotation of `points` on `frame`, or on several cameras' frames ({camera: Frame}, with
    `cameras` the camera of each point)."""
    frames = frame if isinstance(frame, dict) else {frame.camera: frame}
    if cameras is not None and len(cameras) != len(points):
        raise AnnotationError(f"{len(points)} points but {len(cameras)} cameras: give one camera per point")
    first = frames[cameras[0]] if cameras else next(iter(frames.values()))
    used = list(dict.fromkeys(cameras or [first.camera]))
    others = {c: frames[c] for c in used if c != first.camera}
    h, w = first.image.shape[:2]
    ann = Annotation(
        points=[[float(x), float(y)] for x, y in points],
        labels=[str(s) for s in labels],
        image_size=[int(h), int(w)],
        source_repo_id=first.repo_id,
        episode=first.episode,
        frame=first.frame,
        camera=first.camera,
        landmarks=landmarks,
        object_ids=object_ids,
        image=first.image,
        cameras=list(cameras) if others else None,
        image_sizes={c: [int(v) for v in f.image.shape[:2]] for c, f in others.items()},
        images={c: f.image for c, f in others.items()},
    )
    ann.top_face = _top_faces(ann, frames)
    return ann


def _top_faces(ann: Annotation, frames: dict[str, Frame]) -> list | None:
    """Each point's place on its object's top face, from its camera's depth (None without depth), in
    the frame named after the world's axes where every such camera's extrinsics are known
    (ann.top_face_world)."""
    from lerobot_p3po.calibration import dataset_extrinsics
    from lerobot_p3po.top_face import face_coords

    with_depth = [c for c in ann.camera_names if frames[c].depth is not None]
    if not with_depth:
        return None
    ann.validate()  # the callers' one-line errors for bad input, before any is measured
    world = {c: dataset_extrinsics(frames[c].features, frames[c].camera, "fix the recording's calibration")
             for c in with_depth}
    if any(t is None for t in world.values()):
        world = dict.fromkeys(with_depth)
    out: list = [None] * ann.num_points
    for camera in with_depth:
        f, sub = frames[camera], ann.for_camera(camera)
        coords = face_coords(f.depth, f.intrinsics, sub.points_array, sub.image_size, sub.object_ids, world[camera])
        for i, c in zip(ann.indices_of(camera), coords, strict=True):
            out[i] = c
    if not any(c is not None for c in out):
        return None
    ann.top_face_world = all(t is not None for t in world.values()) or None
    return out


def output_path(text: str) -> Path:
    path = Path(text).expanduser()
    if path.suffix.lower() != ".json":
        raise P3POError(f"--output must end in .json (the PNG goes beside it), got {text!r}")
    if path.is_dir():
        raise P3POError(f"--output {text!r} is a folder: give a file name like {path / 'annotation.json'}")
    return path


def report(ann: Annotation, path: Path) -> None:
    pts = ", ".join(f"{lab}=({x:.2f}, {y:.2f})" for lab, (x, y) in zip(ann.point_names, ann.points, strict=True))
    objects = f" on {len(set(ann.object_ids))} objects {ann.object_ids}" if ann.object_ids is not None else ""
    pngs = ", ".join([path.with_suffix(".png").name, *ann.image_files.values()]) if ann.cameras else \
        path.with_suffix(".png").name
    print(f"wrote {path} ({ann.num_points} points: {pts}{objects}) and {pngs} beside it")


# ---- the page ---------------------------------------------------------------------------------------


def web_file(name: str) -> bytes:
    return resources.files("lerobot_p3po.annotation").joinpath("web", name).read_bytes()


class AnnotationServer:
    """The local page: GET / (page), /frame.png?camera=i, /api/info; POST /api/save (validate, write,
    exit). `frames`: one Frame, or {camera: Frame} to offer several cameras (the first first)."""

    def __init__(self, frames: Frame | dict[str, Frame], output: Path, host: str = "127.0.0.1", port: int = 0):
        self.frames = frames if isinstance(frames, dict) else {frames.camera: frames}
        self.frame, self.output = next(iter(self.frames.values())), output
        self.pngs = []
        for f in self.frames.values():
            ok, png = cv2.imencode(".png", cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR))
            assert ok
            self.pngs.append(png.tobytes())
        self.saved: Annotation | None = None
        self.lock = threading.Lock()  # one save at a time
        try:
            self.httpd = ThreadingHTTPServer((host, port), self._handler())
        except OSError as e:
            raise P3POError(f"cannot serve the page on {host}:{port} ({e.strerror}): pass another --port, "
                            "or --port=0 for any free one") from None
        self.httpd.daemon_threads = True

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def info(self) -> dict:
        f = self.frame
        h, w = f.image.shape[:2]
        cams = [{"camera": c, "width": int(x.image.shape[1]), "height": int(x.image.shape[0])}
                for c, x in self.frames.items()]
        return {"repo_id": f.repo_id, "episode": f.episode, "frame": f.frame, "camera": f.camera,
                "width": w, "height": h, "cameras": cams, "output": str(self.output)}

    def png(self, query: str) -> bytes | None:
        """frame.png?camera=i: the i-th camera's frame (0 without a query); None for a bad index."""
        q = dict(kv.split("=", 1) for kv in query.split("&") if "=" in kv)
        i = q.get("camera", "0")
        return self.pngs[int(i)] if i.isdigit() and int(i) < len(self.pngs) else None

    def save(self, body: dict) -> Annotation:
        """Validate what the page sent and write it; AnnotationError/P3POError say what is wrong."""
        points, labels = body.get("points"), body.get("labels")
        if not isinstance(points, list) or not isinstance(labels, list):
            raise P3POError("the page sent no points/labels lists: reload the page")
        try:
            pts = [[float(x), float(y)] for x, y in points]
        except (TypeError, ValueError):
            raise P3POError("points must be [x, y] numbers: reload the page") from None
        if not np.isfinite(np.asarray(pts, dtype=np.float64)).all():
            raise P3POError("points must be finite numbers: reload the page")
        if not all(isinstance(s, str) for s in labels):
            raise P3POError("labels must be text")
        labels = [s.strip() for s in labels]
        if any(not s for s in labels):
            raise AnnotationError("a label is empty: give every point a name")
        cameras = body.get("cameras")
        if cameras is not None and (not isinstance(cameras, list) or not all(c in self.frames for c in cameras)):
            raise P3POError("the page sent cameras the command did not offer: reload the page")
        if cameras is not None and len(cameras) != len(pts):
            raise P3POError("the page sent one camera per point but not as many: reload the page")
        ann = build_annotation(self.frames, pts, labels, object_ids=body.get("object_ids"),
                               cameras=cameras or None).validate()
        ann.object_ids = renumber_objects(ann.object_ids)  # 0..G-1 in order of first appearance
        ann.save(self.output)
        self.saved = ann
        return ann

    def _handler(self):
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, fmt, *args):  # keep the terminal for what matters
                log.debug("%s " + fmt, self.address_string(), *args)

            def _send(self, status: int, body: bytes, ctype: str) -> None:
                self.send_response(status)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def _json(self, status: int, obj: dict) -> None:
                self._send(status, json.dumps(obj).encode(), "application/json")

            def do_GET(self):
                name, _, query = self.path.partition("?")
                name = name.lstrip("/") or "annotate.html"
                png = server.png(query) if name == "frame.png" else None
                if png is not None:
                    self._send(HTTPStatus.OK, png, "image/png")
                elif name == "api/info":
                    self._json(HTTPStatus.OK, server.info())
                elif name == "favicon.ico":
                    self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
                elif name in WEB_FILES:
                    self._send(HTTPStatus.OK, web_file(name), WEB_FILES[name])
                else:
                    self._send(HTTPStatus.NOT_FOUND, b"not found", "text/plain")

            def do_POST(self):
                if self.path != "/api/save":
                    return self._send(HTTPStatus.NOT_FOUND, b"not found", "text/plain")
                try:
                    n = int(self.headers.get("Content-Length", "0"))
                    body = json.loads(self.rfile.read(n) or b"{}")
                except ValueError:
                    body = None
                if not isinstance(body, dict):
                    return self._json(HTTPStatus.BAD_REQUEST, {"error": "the page sent bad JSON: reload it"})
                with server.lock:
                    if server.saved is not None:
                        return self._json(HTTPStatus.CONFLICT, {"error": "already saved: the command has finished"})
                    try:
                        ann = server.save(body)
                    except P3POError as e:
                        return self._json(HTTPStatus.BAD_REQUEST, {"error": str(e)})
                self._json(HTTPStatus.OK, {"ok": True, "path": str(server.output), "num_points": ann.num_points})
                # answer first, then stop serve_forever (which runs in another thread)
                threading.Thread(target=server.httpd.shutdown, daemon=True).start()

        return Handler

    def serve(self, timeout_s: float = 0.0) -> Annotation:
        """Serve until the page saves (or timeout_s passes: P3POError)."""
        timer = None
        if timeout_s > 0:
            timer = threading.Timer(timeout_s, self.httpd.shutdown)
            timer.daemon = True
            timer.start()
        try:
            self.httpd.serve_forever(poll_interval=0.1)
        finally:
            if timer is not None:
                timer.cancel()
            self.httpd.server_close()
        if self.saved is None:
            raise P3POError(f"no annotation saved within {timeout_s:g} s: nothing written; run the command again")
        return self.saved


def can_open_browser() -> bool:
    """A GUI browser can open without blocking this terminal (never in CI or over bare ssh)."""
    if os.environ.get("CI"):
        return False
    if sys.platform in ("darwin", "win32"):
        return True
    # Without a display, webbrowser falls back to text browsers that take over the terminal.
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_in_browser(url: str) -> None:
    threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()


# ---- command -----------------------------------------------------------------------------------------


def run(cfg: AnnotateConfig) -> Annotation:
    out = output_path(cfg.output)
    if cfg.points is not None and cfg.from_landmarks is not None:
        raise P3POError("give either --points or --from_landmarks, not both")
    if cfg.labels is not None and cfg.points is None:
        what = ("--from_landmarks (labels are the landmark names)" if cfg.from_landmarks
                else "the page (edit labels there)")
        raise P3POError(f"--labels goes with --points, not with {what}")
    if cfg.object_ids is not None and cfg.points is None:
        what = ("--from_landmarks (objects come from the recorder's landmark_objects)" if cfg.from_landmarks
                else "the page (press N there to start a new object)")
        raise P3POError(f"--object_ids goes with --points, not with {what}")
    pts = parse_points(cfg.points) if cfg.points is not None else None  # fail before decoding
    labels = parse_labels(cfg.labels) if cfg.labels is not None else None
    object_ids = parse_object_ids(cfg.object_ids) if cfg.object_ids is not None else None
    if object_ids is not None and len(object_ids) != len(pts):
        raise P3POError(f"--object_ids has {len(object_ids)} ids but --points has {len(pts)} points: "
                        "give one object id per point")
    _, meta = dataset_meta(cfg.dataset.repo_id, cfg.dataset.root)
    available = colour_cameras(meta)
    first = cfg.camera or ("observation.image" if "observation.image" in available or not available else available[0])
    per_point = None  # the camera of each given point
    if cfg.cameras is not None and (pts is not None or cfg.from_landmarks is not None):
        per_point = parse_cameras(cfg.cameras, available)
        n = len(pts) if pts is not None else len([s for s in cfg.from_landmarks.split(",") if s.strip()])
        if len(per_point) != n:
            raise P3POError(f"--cameras has {len(per_point)} cameras for {n} points: give one camera per point")
    if pts is not None or cfg.from_landmarks is not None:
        shown = per_point or [first]
    elif cfg.cameras is not None:  # the page: the cameras asked for
        shown = parse_cameras(cfg.cameras, available)
    else:  # the page: every colour camera, the first one first
        shown = [first, *[c for c in available if c != first]]
    frames = read_frames(cfg.dataset.repo_id, cfg.dataset.root, cfg.episode, cfg.frame, shown)
    frame = next(iter(frames.values()))

    if pts is not None:
        ann = build_annotation(frames, pts, labels if labels is not None else default_labels(len(pts)),
                               object_ids=renumber_objects(object_ids), cameras=per_point)
        ann.save(out)
    elif cfg.from_landmarks is not None:
        pts, names, object_ids = landmark_points(frame, cfg.from_landmarks, per_point)
        ann = build_annotation(frames, pts, names, landmarks=names, object_ids=object_ids, cameras=per_point)
        ann.save(out)
    else:
        server = AnnotationServer(frames, out, cfg.host, cfg.port)
        h, w = frame.image.shape[:2]
        more = f" (+ {', '.join(list(frames)[1:])}: the page's camera menu)" if len(frames) > 1 else ""
        print(f"annotate {frame.repo_id} episode {frame.episode} frame {frame.frame} {frame.camera} ({w}x{h}){more}")
        print(f"open {server.url}  (click: add point, drag: move, Delete: remove, N: new object, C: next camera, "
              "Ctrl+Z: undo, Save: write)")
        print(f"remote machine? `ssh -L {server.httpd.server_address[1]}:127.0.0.1:"
              f"{server.httpd.server_address[1]} HOST` and open the URL locally. Ctrl+C quits without saving.",
              flush=True)
        if cfg.open_browser and can_open_browser():
            open_in_browser(server.url)
        t0 = time.monotonic()
        ann = server.serve(cfg.timeout_s)
        log.info("annotated in %.1f s", time.monotonic() - t0)
    report(ann, out)
    return ann


def main(argv: list[str] | None = None) -> int:
    cfg = parse_flags(AnnotateConfig, sys.argv[1:] if argv is None else list(argv))
    run(cfg)
    return 0
