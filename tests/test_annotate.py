"""`lerobot-p3po annotate`: the non-interactive paths, the page server's API and the errors."""

from __future__ import annotations

import json
import re
import threading
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import cli_in_process

from lerobot_p3po.annotation import Annotation, AnnotationError
from lerobot_p3po.annotation import page as annotate
from lerobot_p3po.errors import P3POError

REPO = "local/annotate_test"
LANDMARKS = ("object_top_center", "left_fingertip", "gripper_center")
EPISODES, FRAMES, SIZE = 2, 3, 224


def picture(episode: int, frame: int) -> np.ndarray:
    """A synthetic frame: a gradient with a white square that moves with frame and episode."""
    img = np.zeros((SIZE, SIZE, 3), np.uint8)
    img[..., 0] = np.arange(SIZE, dtype=np.uint8)[None, :]
    img[..., 2] = np.arange(SIZE, dtype=np.uint8)[:, None]
    y0, x0 = 40 + 20 * frame, 60 + 50 * episode
    img[y0:y0 + 24, x0:x0 + 24] = 255
    return img


def landmarks(episode: int, frame: int) -> np.ndarray:
    """[u0, v0, u1, v1, ...]: sub-pixel values that differ per frame; gripper_center off-image."""
    return np.array([72.25 + frame, 52.5 + 10 * episode, 30.75, 100.0 + frame, 250.0, 10.0], np.float32)


def make_dataset(root: Path, visual: str) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        "observation.image": {"dtype": visual, "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        "observation.landmarks_px": {"dtype": "float32", "shape": (2 * len(LANDMARKS),),
                                     "names": [f"{n}.{c}" for n in LANDMARKS for c in ("u", "v")]},
        "observation.landmarks_visible": {"dtype": "float32", "shape": (len(LANDMARKS),),
                                          "names": list(LANDMARKS)},
    }
    if visual == "video":  # a second camera, to check that only the asked one matters
        feats["observation.images.wrist"] = dict(feats["observation.image"])
    ds = LeRobotDataset.create(REPO, fps=10, features=feats, root=root, use_videos=visual == "video")
    for e in range(EPISODES):
        for f in range(FRAMES):
            frame = {"observation.image": picture(e, f), "observation.state": np.zeros(2, np.float32),
                     "action": np.zeros(2, np.float32), "observation.landmarks_px": landmarks(e, f),
                     "observation.landmarks_visible": np.array([1, 0, 1], np.float32), "task": "lift"}
            if visual == "video":
                frame["observation.images.wrist"] = 255 - picture(e, f)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def video_ds(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("ds") / "video", "video")


@pytest.fixture(scope="module")
def image_ds(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("ds") / "image", "image")


def cmd(root: Path, out: Path, *flags: str) -> list[str]:
    return [f"--dataset.repo_id={REPO}", f"--dataset.root={root}", f"--output={out}", *flags]


def cli_error(capfd, argv: list[str]) -> str:
    r = cli_in_process(capfd, ["annotate", *argv])
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert err and err[-1].startswith("error: "), err
    assert "Traceback" not in "\n".join(err)
    return err[-1]


# ---- the non-interactive paths --------------------------------------------------------------------


def test_points_write_json_and_png_in_original_pixels(image_ds, tmp_path):
    out = tmp_path / "sub" / "ann.json"
    assert annotate.main(cmd(image_ds, out, "--episode=1", "--frame=2", "--points=[[12.25, 40.5], [223, 0]]",
                             '--labels=["handle", "lid"]')) == 0
    d = json.loads(out.read_text())
    assert d["points"] == [[12.25, 40.5], [223.0, 0.0]]  # sub-pixel kept, edges allowed
    assert d["labels"] == ["handle", "lid"]
    assert d["image_size"] == [SIZE, SIZE]
    assert (d["source_repo_id"], d["episode"], d["frame"], d["camera"]) == (REPO, 1, 2, "observation.image")
    assert d["created"] and d["image_file"] == "ann.png" and d["landmarks"] is None
    assert d["object_ids"] is None  # not given: the pipeline groups the points by proximity
    png = cv2.cvtColor(cv2.imread(str(out.with_suffix(".png"))), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(png, picture(1, 2))  # image datasets are lossless: exact frame
    ann = Annotation.load(out)
    assert ann.labels == ["handle", "lid"] and ann.image.shape == (SIZE, SIZE, 3)


def test_points_with_object_ids(image_ds, tmp_path, capsys):
    out = tmp_path / "obj.json"
    annotate.main(cmd(image_ds, out, "--points=[[10, 10], [20, 20], [90, 90]]", "--object_ids=[4, 4, 1]"))
    assert json.loads(out.read_text())["object_ids"] == [0, 0, 1]  # renumbered by first appearance
    assert "on 2 objects [0, 0, 1]" in capsys.readouterr().out
    annotate.main(cmd(image_ds, out, "--points=[[10, 10], [20, 20]]", "--object_ids=1,0"))
    assert Annotation.load(out).object_ids == [0, 1]


def test_video_frame_is_the_asked_one(video_ds, tmp_path):
    out = tmp_path / "ann.json"
    annotate.main(cmd(video_ds, out, "--episode=1", "--frame=1", "--points=[[5, 5]]"))
    png = cv2.cvtColor(cv2.imread(str(out.with_suffix(".png"))), cv2.COLOR_BGR2RGB).astype(float)
    errs = {(e, f): np.abs(png - picture(e, f)).mean() for e in range(EPISODES) for f in range(FRAMES)}
    assert min(errs, key=errs.get) == (1, 1) and errs[(1, 1)] < 3.0  # lossy video, right frame
    assert json.loads(out.read_text())["labels"] == ["p0"]  # default labels


def test_other_camera(video_ds, tmp_path):
    out = tmp_path / "wrist.json"
    annotate.main(cmd(video_ds, out, "--camera=observation.images.wrist", "--points=[[5, 5], [6, 7]]",
                      "--labels=a,b"))
    d = json.loads(out.read_text())
    assert d["camera"] == "observation.images.wrist" and d["labels"] == ["a", "b"]
    png = cv2.cvtColor(cv2.imread(str(out.with_suffix(".png"))), cv2.COLOR_BGR2RGB).astype(float)
    assert np.abs(png - (255 - picture(0, 0))).mean() < 3.0


def test_from_landmarks_is_a_perfect_click(image_ds, tmp_path):
    out = tmp_path / "lm.json"
    annotate.main(cmd(image_ds, out, "--episode=1", "--frame=2", "--from_landmarks=left_fingertip,object_top_center"))
    d = json.loads(out.read_text())
    lm = landmarks(1, 2)
    assert d["points"] == [[float(lm[2]), float(lm[3])], [float(lm[0]), float(lm[1])]]  # order as asked
    assert d["labels"] == d["landmarks"] == ["left_fingertip", "object_top_center"]


# ---- errors: one line each ------------------------------------------------------------------------


@pytest.mark.parametrize("flags, message", [
    (["--episode=2"], "episode 2 is out of range: local/annotate_test has 2 episodes (0..1)"),
    (["--episode=-1"], "episode -1 is out of range"),
    (["--frame=3"], "frame 3 is out of range: episode 0 has 3 frames (0..2)"),
    (["--camera=observation.images.top"],
     ("camera 'observation.images.top' is not in local/annotate_test: pass --camera= one of "
      "observation.image, observation.images.wrist")),
    (["--points=[[10, 10], [300, 10]]"], "point 1 (p1) at [300.0, 10.0] is outside the 224x224 image"),
    (["--points=[[10, 10], [-0.5, 10]]"], "is outside the 224x224 image"),
    (["--points=[[10, 10], [10.3, 10.2]]"], "points 0 (p0) and 1 (p1) are the same pixel"),
    (["--points=[[10, 10]]", "--labels=a,b"], "1 points but 2 labels"),
    (["--points=[[10, 10], [20, 20]]", "--labels=a,a"], "labels must be unique"),
    (["--points=[[10, 10], [20, 20]]", "--labels=a,"], "--labels has an empty label"),
    (["--points=[10, 10]"], "--points must be a list of [x, y] pairs"),
    (["--points=nonsense"], "--points must be JSON like"),
    (["--points=[]"], "--points must be a list of [x, y] pairs"),
    (["--from_landmarks=object_top_center,door_handle"],
     "unknown landmark(s) door_handle: choose from object_top_center, left_fingertip, gripper_center"),
    (["--from_landmarks=gripper_center"], "is outside the 224x224 image"),
    (["--from_landmarks=left_fingertip,left_fingertip"], "names a landmark twice"),
    (["--from_landmarks=object_top_center", "--points=[[1, 1]]"], "either --points or --from_landmarks"),
    (["--from_landmarks=object_top_center", "--labels=a"], "--labels goes with --points"),
    (["--points=[[10, 10], [20, 20], [30, 30]]", "--object_ids=[0, 1]"],
     "--object_ids has 2 ids but --points has 3 points: give one object id per point"),
    (["--points=[[10, 10], [20, 20]]", "--object_ids=[0, 0.5]"], "--object_ids must be a list of non-negative"),
    (["--points=[[10, 10], [20, 20]]", "--object_ids=[puck, hand]"], "--object_ids must be a list of non-negative"),
    (["--points=[[10, 10], [20, 20]]", "--object_ids=[true, 0]"], "--object_ids must be a list of non-negative"),
    (["--points=[[10, 10], [20, 20]]", "--object_ids=0,-1"], "--object_ids must be a list of non-negative"),
    (["--object_ids=[0]"], "--object_ids goes with --points, not with the page"),
    (["--from_landmarks=object_top_center", "--object_ids=[0]"], "--object_ids goes with --points, not with "
                                                                "--from_landmarks"),
])
def test_bad_input_is_one_line_error(video_ds, tmp_path, capfd, flags, message):
    out = tmp_path / "ann.json"
    line = cli_error(capfd, cmd(video_ds, out, *flags))
    assert message in line, line
    assert not out.exists() and not out.with_suffix(".png").exists()


@pytest.mark.parametrize("flag, message", [
    ("--dataset.repo_idd=x", "unrecognized arguments: --dataset.repo_idd=x"),
    ("--episode=abc", "Couldn't parse 'abc' into an int"),
])
def test_bad_flag_is_one_line_error_from_the_command(tmp_path, flag, message):
    """The real entry point: a misspelt flag or a bad value is one `error:` line, exit 2, not argparse's usage."""
    import subprocess
    import sys

    r = subprocess.run([str(Path(sys.executable).parent / "lerobot-p3po"), "annotate", flag], check=False,
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert message in lines[0], lines[0]


def test_missing_dataset(tmp_path, capfd):
    line = cli_error(capfd, cmd(tmp_path / "nowhere", tmp_path / "a.json", "--points=[[1, 1]]"))
    assert "is not a LeRobot dataset" in line and "nowhere" in line
    line = cli_error(capfd, ["--points=[[1, 1]]"])
    assert "--dataset.repo_id" in line


def test_output_must_be_json(image_ds, tmp_path, capfd):
    assert "--output must end in .json" in cli_error(capfd, cmd(image_ds, tmp_path / "a.txt", "--points=[[1, 1]]"))


def test_no_landmarks_column(tmp_path, capfd):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.image": {"dtype": "image", "shape": (8, 8, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create("local/plain", fps=10, features=feats, root=tmp_path / "plain", use_videos=False)
    ds.add_frame({"observation.image": np.zeros((8, 8, 3), np.uint8), "task": "t"})
    ds.save_episode()
    ds.finalize()
    line = cli_error(capfd, ["--dataset.repo_id=local/plain", f"--dataset.root={tmp_path / 'plain'}",
                              f"--output={tmp_path / 'a.json'}", "--from_landmarks=object_top_center"])
    assert "has no observation.landmarks_px column" in line


def small_annotation(**kw) -> Annotation:
    return Annotation(points=[[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]], labels=["a", "b", "c"], image_size=[16, 16], **kw)


@pytest.mark.parametrize("object_ids, message", [
    ([0, 1], "3 points but 2 object_ids: give one object id per point"),
    ([0, 0, 1, 1], "3 points but 4 object_ids"),
    ([0, 1.0, 1], "object_ids must be a list of non-negative integers, one per point, got [0, 1.0, 1]"),
    (["puck", "puck", "hand"], "object_ids must be a list of non-negative integers"),
    ([True, False, True], "object_ids must be a list of non-negative integers"),
    ([0, -1, 1], "object_ids must be a list of non-negative integers"),
    ("001", "object_ids must be a list of non-negative integers"),
])
def test_bad_object_ids_are_one_line_errors(tmp_path, object_ids, message):
    with pytest.raises(AnnotationError) as e:
        small_annotation(object_ids=object_ids).validate()
    assert message in str(e.value) and "\n" not in str(e.value)
    path = small_annotation(object_ids=[0, 0, 1]).save(tmp_path / "a.json")  # a hand-edited file: the same
    d = json.loads(path.read_text())
    d["object_ids"] = object_ids
    path.write_text(json.dumps(d))
    with pytest.raises(AnnotationError, match="object_ids"):
        Annotation.load(path)


def test_object_ids_round_trip(tmp_path):
    assert small_annotation(object_ids=None).validate().object_ids is None
    path = small_annotation(object_ids=[0, 1, 0]).save(tmp_path / "a.json")
    assert Annotation.load(path).object_ids == [0, 1, 0]


def test_starts_round_trip_and_bad_starts_are_one_line(tmp_path):
    """Annotation.starts (where the points start in a dataset, written by propagate): saved, loaded,
    split per camera; absent from the file when unknown; a malformed entry is a one-line error."""
    starts = [[1.5, 1.0, 0.5], [5.0, 5.5, 1.0], [9.0, 9.0, 0.0]]
    path = small_annotation(starts=starts).save(tmp_path / "a.json")
    assert Annotation.load(path).starts == starts
    assert "starts" not in json.loads(small_annotation().save(tmp_path / "b.json").read_text())
    two = small_annotation(starts=starts, cameras=["front", "side", "front"], camera="front",
                           image_sizes={"side": [16, 16]}).validate()
    assert two.for_camera("side").starts == [starts[1]] and two.for_camera("front").starts == [starts[0], starts[2]]
    for bad in ([[1, 1, 0]], [[1, 1], [5, 5], [9, 9]], [[1, 1, -1], [5, 5, 0], [9, 9, 0]],
                [[1, float("nan"), 0], [5, 5, 0], [9, 9, 0]], "near"):
        with pytest.raises(AnnotationError) as e:
            small_annotation(starts=bad).validate()
        assert "starts must hold one [x, y, spread >= 0] per point" in str(e.value) and "\n" not in str(e.value)


def test_top_face_world_round_trip_and_bad_values_are_one_line(tmp_path):
    """Annotation.top_face_world (top-face places in the world-named frame): saved, loaded, split per
    camera, absent from the file when unknown; a non-boolean, or one without top_face, a one-line error."""
    faces = [[0.0, 0.0, 1.0], [1.0, 1.0, 1.0], None]
    path = small_annotation(top_face=faces, top_face_world=True).save(tmp_path / "a.json")
    assert Annotation.load(path).top_face_world is True
    assert "top_face_world" not in json.loads(small_annotation(top_face=faces).save(tmp_path / "b.json").read_text())
    two = small_annotation(top_face=faces, top_face_world=True, cameras=["front", "side", "front"], camera="front",
                           image_sizes={"side": [16, 16]}).validate()
    assert two.for_camera("side").top_face_world is True
    for kw in ({"top_face": faces, "top_face_world": "yes"}, {"top_face_world": True}):
        with pytest.raises(AnnotationError) as e:
            small_annotation(**kw).validate()
        assert "top_face_world must be true or false beside top_face" in str(e.value) and "\n" not in str(e.value)


# ---- the page server's API (the browser test drives the page itself) -----------------------------


def http(url: str, body: dict | None = None) -> tuple[int, bytes]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_server_validates_then_saves_and_exits(image_ds, tmp_path):
    frame = annotate.read_frame(REPO, str(image_ds), 0, 1, "observation.image")
    out = tmp_path / "page.json"
    server = annotate.AnnotationServer(frame, out)
    assert server.url.startswith("http://127.0.0.1:")
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("ann", server.serve(timeout_s=60)))
    thread.start()

    status, page = http(server.url)
    assert status == 200 and b"annotate.js" in page
    for name in ("annotate.js", "annotate.css"):
        assert http(server.url + name)[0] == 200
    assert http(server.url + "../annotation.py")[0] == 404
    status, png = http(server.url + "frame.png")
    img = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(img, picture(0, 1))
    info = json.loads(http(server.url + "api/info")[1])
    assert (info["width"], info["height"], info["episode"], info["frame"]) == (SIZE, SIZE, 0, 1)

    for body, message in [
        ({"points": [], "labels": []}, "has no points"),
        ({"points": [[1, 1], [1.2, 1]], "labels": ["a", "b"]}, "same pixel"),
        ({"points": [[1, 1], [9, 9]], "labels": ["a", "a"]}, "labels must be unique"),
        ({"points": [[1, 1]], "labels": [" "]}, "a label is empty"),
        ({"points": [[1, 500]], "labels": ["a"]}, "outside the 224x224 image"),
        ({"points": [["x", 1]], "labels": ["a"]}, "points must be [x, y] numbers"),
        ({"nothing": 1}, "no points/labels"),
        ({"points": [[1, 1], [9, 9]], "labels": ["a", "b"], "object_ids": [0]}, "2 points but 1 object_ids"),
        ({"points": [[1, 1], [9, 9]], "labels": ["a", "b"], "object_ids": ["x", "y"]}, "non-negative integers"),
        ({"points": [[1, 1], [9, 9]], "labels": ["a", "b"], "object_ids": 1}, "non-negative integers"),
    ]:
        status, reply = http(server.url + "api/save", body)
        assert status == 400 and message in json.loads(reply)["error"], reply
    assert not out.exists() and thread.is_alive()  # errors keep the page open

    status, reply = http(server.url + "api/save", {"points": [[3.25, 4.75], [100, 200], [50, 50]],
                                                   "labels": ["a", "b", "c"], "object_ids": [7, 3, 7]})
    assert status == 200 and json.loads(reply)["num_points"] == 3
    thread.join(timeout=10)
    assert not thread.is_alive()  # saving ends the command
    ann = Annotation.load(out)
    assert ann.points == [[3.25, 4.75], [100.0, 200.0], [50.0, 50.0]] and ann.labels == ["a", "b", "c"]
    assert ann.object_ids == [0, 1, 0]  # renumbered 0..G-1 in order of first appearance
    assert (ann.episode, ann.frame) == (0, 1) and result["ann"].labels == ["a", "b", "c"]


def test_server_timeout_writes_nothing(image_ds, tmp_path):
    frame = annotate.read_frame(REPO, str(image_ds), 0, 0, "observation.image")
    server = annotate.AnnotationServer(frame, tmp_path / "t.json")
    with pytest.raises(P3POError, match="no annotation saved within 0.3 s"):
        server.serve(timeout_s=0.3)
    assert not (tmp_path / "t.json").exists()


def test_never_opens_a_browser_in_ci(monkeypatch):
    monkeypatch.setenv("CI", "true")
    assert not annotate.can_open_browser()
    monkeypatch.delenv("CI")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(annotate.sys, "platform", "linux")
    assert not annotate.can_open_browser()  # no display: text browsers would take the terminal


@pytest.mark.parametrize("text, labels", [
    ('["handle", "lid"]', ["handle", "lid"]),
    ("['handle', 'lid']", ["handle", "lid"]),  # what draccus hands over for --labels=[handle, lid]
    ("handle, lid", ["handle", "lid"]),
])
def test_label_flag_forms(text, labels):
    assert annotate.parse_labels(text) == labels


def test_points_flag_forms():
    assert annotate.parse_points("[[1, 2.5], [3, 4]]") == [[1.0, 2.5], [3.0, 4.0]]
    assert annotate.parse_points("[[1.0, 2.5]]") == [[1.0, 2.5]]
    with pytest.raises(P3POError, match="finite"):
        annotate.parse_points("[[NaN, 1]]")


@pytest.mark.slow
def test_from_landmarks_on_a_recorded_sim_episode(tmp_path):
    """The real recorder's dataset: the landmark names and their per-frame projections line up."""
    import subprocess
    import sys

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.sims.xarm import LANDMARK_NAMES

    root = tmp_path / "xarm_lift"
    r = subprocess.run([str(Path(sys.executable).parent / "lerobot-p3po"), "record", "--env.type=xarm",
                        "--dataset.repo_id=local/xarm_lift", f"--dataset.root={root}", "--num_episodes=1",
                        "--seed=0"], check=False, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    names = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip", "right_fingertip"]
    assert set(names) <= set(LANDMARK_NAMES)
    out = tmp_path / "ann.json"
    annotate.main(["--dataset.repo_id=local/xarm_lift", f"--dataset.root={root}", "--frame=5",
                   f"--output={out}", f"--from_landmarks={','.join(names)}"])
    ann = Annotation.load(out)
    row = LeRobotDataset("local/xarm_lift", root=root)[5]
    px = row["observation.landmarks_px"].numpy().reshape(-1, 2)
    want = [px[LANDMARK_NAMES.index(n)].tolist() for n in names]
    np.testing.assert_allclose(ann.points, want, atol=1e-4)
    assert ann.labels == ann.landmarks == names and ann.image_size == [224, 224]
    frame = (row["observation.image"].numpy().transpose(1, 2, 0) * 255).round()
    assert np.abs(ann.image.astype(float) - frame).mean() < 1.0  # the same decoded frame


def test_port_in_use_is_one_line_error(image_ds, tmp_path):
    import socket

    frame = annotate.read_frame(REPO, str(image_ds), 0, 0, "observation.image")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(P3POError, match=f"cannot serve the page on 127.0.0.1:{port}"):
            annotate.AnnotationServer(frame, tmp_path / "a.json", port=port)


# ---- several cameras (annotation version 2) --------------------------------------------------------
def two_camera_annotation(**kw) -> Annotation:
    front, side = np.full((40, 60, 3), 10, np.uint8), np.full((30, 50, 3), 200, np.uint8)
    base = {"points": [[1, 1], [20, 30], [1, 1]], "labels": ["a", "b", "a"], "image_size": [40, 60],
            "camera": "observation.images.front", "image": front,
            "cameras": ["observation.images.front", "observation.images.front", "observation.images.side"],
            "image_sizes": {"observation.images.side": [30, 50]}, "images": {"observation.images.side": side},
            "object_ids": [0, 1, 1]}
    return Annotation(**{**base, **kw})


def test_two_camera_annotation_round_trip_and_v1_compatibility(tmp_path):
    ann = two_camera_annotation().validate()  # the same pixel and label on two cameras is fine
    path = ann.save(tmp_path / "ann.json")
    saved = json.loads(path.read_text())
    assert saved["version"] == 2 and saved["image_files"] == {"observation.images.side": "ann.side.png"}
    back = Annotation.load(path)
    np.testing.assert_array_equal(back.images["observation.images.side"], ann.images["observation.images.side"])
    assert back.camera_names == ["observation.images.front", "observation.images.side"]
    assert back.point_names == ["front/a", "front/b", "side/a"]
    side = back.for_camera("observation.images.side")
    assert (side.points, side.labels, side.image_size, side.object_ids) == ([[1, 1]], ["a"], [30, 50], [0])
    embedded = Annotation.from_dict(back.to_dict(with_image=True))  # what a checkpoint carries
    np.testing.assert_array_equal(embedded.images["observation.images.side"], ann.images["observation.images.side"])
    # One camera stays a version-1 file (older releases read it), without the new fields.
    one = Annotation(points=[[1, 1]], labels=["a"], image_size=[40, 60], cameras=["observation.image"]).validate()
    assert one.cameras is None and one.to_dict()["version"] == 1 and "cameras" not in one.to_dict()
    old = {"points": [[1, 1]], "labels": ["a"], "image_size": [40, 60], "version": 1}
    assert Annotation.from_dict(old).validate().point_names == ["a"]


@pytest.mark.parametrize("kw, message", [
    ({"cameras": ["observation.images.front"]}, "3 points but 1 cameras"),
    ({"image_sizes": {}}, "no image size [height, width] for camera observation.images.side"),
    ({"points": [[1, 1], [20, 30], [55, 1]]}, "outside the 50x30 image of observation.images.side"),
    ({"camera": "observation.images.side"}, "the first point is on observation.images.front"),
    ({"labels": ["a", "a", "b"]}, "labels must be unique on each camera"),
    ({"images": {"observation.images.side": np.zeros((5, 5, 3), np.uint8)}}, "reference image is 5x5"),
])
def test_bad_two_camera_annotations_are_one_line(kw, message):
    with pytest.raises(AnnotationError, match=re.escape(message)):
        two_camera_annotation(**kw).validate()
