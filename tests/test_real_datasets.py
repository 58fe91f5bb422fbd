"""Real-robot datasets: an SO-101-shaped recording written by LeRobot's own writer (two 480x640
cameras `observation.images.*`, 30 fps, 6 joints, no depth, no intrinsics) annotated with the real
`lerobot-p3po annotate --points`, propagated in 2D and trained with the real `lerobot-train`;
datasets found by repo id (LeRobot's cache, offline); --intrinsics; LeRobot's native depth maps."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from lerobot_p3po.processors import propagate as prop

from lerobot_p3po import calibration
from lerobot_p3po.dataset.frames import find_depth_key
from lerobot_p3po.dataset.source import locate_dataset
from lerobot_p3po.dataset.synthetic import CAMERAS, SO101_JOINTS, make_so101_dataset, marks
from lerobot_p3po.errors import P3POError

from helpers import BIN, ENV, run, run_ok

REPO, FRONT, WRIST = "local/so101_synthetic", CAMERAS[0], CAMERAS[1]
EPISODES, LENGTH = 2, 40
LABELS = ["disc_mark", "square_corner", "triangle"]


def tree_hash(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def clicked_points(episode: int = 0, t: int = 0) -> np.ndarray:
    return marks(episode, t, 0)


@pytest.fixture(scope="module")
def so101(tmp_path_factory):
    base = tmp_path_factory.mktemp("so101")
    src = base / "src"
    make_so101_dataset(src, episodes=EPISODES, length=LENGTH, repo_id=REPO)
    ann = base / "ann" / "annotation.json"
    run_ok([BIN / "lerobot-p3po", "annotate", f"--dataset.repo_id={REPO}", f"--dataset.root={src}",
            f"--camera={FRONT}", f"--points={json.dumps(clicked_points().round(1).tolist())}",
            f"--labels={json.dumps(LABELS)}", "--object_ids=[0,1,2]", f"--output={ann}"], timeout=120)
    return base, src, ann


def args(src, ann, dst, *extra, repo=REPO):
    return [f"--dataset.repo_id={repo}", *([f"--dataset.root={src}"] if src else []), f"--annotation={ann}",
            "--output.repo_id=local/so101_kp", *([f"--output.root={dst}"] if dst else []), *extra]


@pytest.fixture(scope="module")
def propagated(so101):
    base, src, ann = so101
    before = tree_hash(src)
    dst = base / "kp"
    prop.main(args(src, ann, dst, "--depth=none"))
    assert tree_hash(src) == before, "the source dataset was modified"
    return dst


def _table(root: Path):
    import pyarrow.parquet as pq

    return pq.read_table(sorted((root / "data").glob("*/*.parquet"))).to_pandas()


def test_so101_2d_columns_and_tracking(propagated):
    info = json.loads((propagated / "meta" / "info.json").read_text())
    feats = info["features"]
    assert feats[prop.KEYPOINTS]["shape"] == [9] and feats[prop.KEYPOINTS_2D]["shape"] == [6]
    assert feats[prop.KEYPOINTS_VISIBLE]["names"] == LABELS
    assert FRONT in feats and WRIST in feats and feats["observation.state"]["names"] == SO101_JOINTS
    kinfo = feats[prop.KEYPOINTS]["info"]
    assert kinfo["p3po_pipeline"]["depth"] == "none" and kinfo["camera"] == FRONT
    assert "camera_intrinsics" not in kinfo  # 2D: none given, none needed
    t = _table(propagated)
    assert len(t) == EPISODES * LENGTH
    kp = np.stack(t[prop.KEYPOINTS].values).reshape(len(t), 3, 3)
    uv = np.stack(t[prop.KEYPOINTS_2D].values).reshape(len(t), 3, 2)
    assert np.all(kp[..., 2] == 0) and np.allclose(kp[..., :2], uv)  # --depth=none: pixels, z = 0
    # The points follow the rendered objects (every episode, every frame).
    truth = np.stack([clicked_points(e, f) for e, f in zip(t["episode_index"], t["frame_index"], strict=True)])
    err = np.linalg.norm(uv - truth, axis=-1)
    assert np.median(err) < 2.0 and np.mean(err < 5) > 0.9, (np.median(err), np.mean(err < 5))
    assert np.stack(t[prop.KEYPOINTS_VISIBLE].values).mean() > 0.9


def test_so101_trains_with_lerobot_train(propagated, tmp_path):
    """p3po on a 2D (--depth=none) keypoint dataset whose cameras are observation.images.*."""
    out = tmp_path / "train"
    r = run([BIN / "lerobot-train", "--policy.type=p3po", "--dataset.repo_id=local/so101_kp",
             f"--dataset.root={propagated}", "--policy.device=cpu", "--policy.push_to_hub=false",
             "--wandb.enable=false", "--steps=4", "--batch_size=8", "--num_workers=0", "--save_freq=4",
             "--log_freq=2", "--policy.dim_model=64", f"--output_dir={out}"], timeout=170)
    assert r.returncode == 0, r.stderr[-3000:]
    cfg = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert cfg["type"] == "p3po"


def test_repo_id_from_lerobot_cache_offline(so101, tmp_path, monkeypatch):
    """No --dataset.root, no --output.root: the source comes from HF_LEROBOT_HOME/<repo_id> (then
    LeRobot's Hub cache), the output goes to HF_LEROBOT_HOME/<output.repo_id>; offline."""
    from lerobot.utils import constants

    _, src, ann = so101
    home = tmp_path / "home"
    shutil.copytree(src, home / "someone" / "so101")
    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", home)
    monkeypatch.setattr(constants, "HF_LEROBOT_HUB_CACHE", home / "hub")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    prop.main(args(None, ann, None, "--depth=none", "--output.points_only=true", repo="someone/so101"))
    out = home / "local" / "so101_kp"
    assert (out / "meta" / "info.json").is_file() and prop.KEYPOINTS in json.loads(
        (out / "meta" / "info.json").read_text())["features"]
    # A snapshot in LeRobot's Hub cache at the v3.0 tag, as LeRobot downloads it: found without network.
    snap = home / "hub" / "datasets--someone--cached" / "snapshots" / ("a" * 40)
    shutil.copytree(src, snap)
    (snap.parents[1] / "refs").mkdir()
    (snap.parents[1] / "refs" / "v3.0").write_text("a" * 40)
    assert locate_dataset("someone/cached", None) == snap
    with pytest.raises(P3POError, match="run once with network to download it, or pass --dataset.root") as e:
        locate_dataset("nobody/nothing", None)
    assert "\n" not in str(e.value)


def test_missing_repo_id_is_one_line_on_the_command_line(so101, tmp_path):
    _, _, ann = so101
    env = {**ENV, "HF_LEROBOT_HOME": str(tmp_path / "empty")}
    r = run([BIN / "lerobot-p3po", "propagate", *args(None, ann, tmp_path / "o", "--depth=none",
                                                       repo="nobody/nothing")], timeout=120, env=env)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "--dataset.root" in lines[0] and "network" in lines[0], lines


def _one_line_error(argv, match):
    with pytest.raises(P3POError, match=match) as e:
        prop.main(argv)
    assert "\n" not in str(e.value)


def test_intrinsics_errors(so101, tmp_path):
    _, src, ann = so101
    before = tree_hash(src)
    o = tmp_path / "o"
    _one_line_error(args(src, ann, o, "--depth=depth_anything"), r"--intrinsics=fx,fy,cx,cy .* or use --depth=none")
    _one_line_error(args(src, ann, o, "--depth=dataset"), "no depth column")
    _one_line_error(args(src, ann, o, "--depth=depth_anything", "--intrinsics=600,600,320"), "not fx,fy,cx,cy")
    _one_line_error(args(src, ann, o, "--depth=depth_anything", "--intrinsics=600,600,900,240"), "outside")
    _one_line_error(args(src, ann, o, "--depth=depth_anything", "--intrinsics=-6,600,320,240"), "focal length")
    bad = tmp_path / "k.json"
    bad.write_text(json.dumps({"observation.images.top": np.eye(3).tolist()}))
    _one_line_error(args(src, ann, o, "--depth=depth_anything", f"--intrinsics={bad}"), "which the dataset lacks")
    bad.write_text(json.dumps({FRONT: [[600, 0, 320], [0, 600, 240]]}))
    _one_line_error(args(src, ann, o, "--depth=depth_anything", f"--intrinsics={bad}"), "not a 3x3")
    bad.write_text("{not json")
    _one_line_error(args(src, ann, o, "--depth=depth_anything", f"--intrinsics={bad}"), "not readable JSON")
    _one_line_error(args(src, ann, o, "--depth=depth_anything", f"--intrinsics={tmp_path / 'no.json'}"),
                    "no such file")
    assert not o.exists() and tree_hash(src) == before


def test_parse_intrinsics_forms(tmp_path):
    k = calibration.parse_intrinsics("610.5,612,320,240")[None]
    assert k.tolist() == [[610.5, 0, 320], [0, 612, 240], [0, 0, 1]]
    f = tmp_path / "k.json"
    f.write_text(json.dumps({FRONT: [600, 0, 320, 0, 600, 240, 0, 0, 1]}))  # flat row-major, as envs give it
    assert calibration.parse_intrinsics(str(f))[FRONT][1, 2] == 240


def test_find_depth_key_conventions():
    cam = {"dtype": "video", "shape": [480, 640, 3]}
    depth = {"dtype": "video", "shape": [480, 640, 1], "info": {"is_depth_map": True}}
    assert find_depth_key({FRONT: cam, f"{FRONT}_depth": depth, "observation.images.top": depth}, FRONT) \
        == f"{FRONT}_depth"
    assert find_depth_key({"observation.image": cam, "observation.depth": depth}, "observation.image") \
        == "observation.depth"
    assert find_depth_key({FRONT: cam, "observation.images.top": depth}, FRONT) == "observation.images.top"
    feats = {FRONT: cam, "observation.images.a": depth, "observation.images.b": depth}
    with pytest.raises(P3POError, match="several depth maps"):
        find_depth_key(feats, FRONT)
    assert find_depth_key(feats, FRONT, "observation.images.b") == "observation.images.b"
    with pytest.raises(P3POError, match="not a column"):
        find_depth_key(feats, FRONT, "observation.nope")
    with pytest.raises(P3POError, match="camera's size"):
        find_depth_key({FRONT: cam, "observation.depth": {**depth, "shape": [240, 320, 1]}}, FRONT)


@pytest.fixture(scope="module")
def with_depth(tmp_path_factory):
    """The same scene with a RealSense-style native depth map (uint16 mm, LeRobot's depth codec)."""
    root = tmp_path_factory.mktemp("so101_depth") / "src"
    make_so101_dataset(root, episodes=1, length=15, repo_id="local/so101_depth", depth=True)
    return root


def test_native_depth_map_reads_as_metres(with_depth):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.dataset.frames import episode_frames
    from lerobot_p3po.dataset.synthetic import depth_mm

    info = json.loads((with_depth / "meta" / "info.json").read_text())["features"][f"{FRONT}_depth"]["info"]
    assert info["is_depth_map"] and info["depth_unit"] == "mm"  # what LeRobot's writer recorded
    ds = LeRobotDataset("local/so101_depth", root=with_depth)
    rgb, d = episode_frames(ds, 0, FRONT, f"{FRONT}_depth")
    truth = np.stack([depth_mm(0, t)[..., 0] for t in range(15)]) / 1000.0
    assert d.shape == truth.shape and np.abs(d - truth).max() < 0.003  # 12-bit log codec: <= 2.4 mm at 1 m


def test_depth_by_convention_and_intrinsics_file(with_depth, so101, tmp_path):
    """--depth=dataset finds observation.images.front_depth; the intrinsics come from a JSON file
    for both cameras and are recorded in the output's meta."""
    _, _, ann = so101
    before = tree_hash(with_depth)
    kfile = tmp_path / "intrinsics.json"
    k_front = [[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]]
    kfile.write_text(json.dumps({FRONT: k_front, WRIST: [[450.0, 0, 320.0], [0, 450.0, 240.0], [0, 0, 1]]}))
    dst = tmp_path / "kp3d"
    prop.main(args(with_depth, ann, dst, f"--intrinsics={kfile}", repo="local/so101_depth"))
    assert tree_hash(with_depth) == before
    feats = json.loads((dst / "meta" / "info.json").read_text())["features"]
    kinfo = feats[prop.KEYPOINTS]["info"]
    assert kinfo["camera_intrinsics"] == k_front and kinfo["intrinsics_source"] == "--intrinsics"
    assert feats[FRONT]["info"]["camera_intrinsics"] == k_front
    assert feats[WRIST]["info"]["camera_intrinsics"][0][0] == 450  # every camera the file names
    t = _table(dst)
    kp = np.stack(t[prop.KEYPOINTS].values).reshape(len(t), 3, 3)
    uv = np.stack(t[prop.KEYPOINTS_2D].values).reshape(len(t), 3, 2)
    table_z = 0.9 - 0.2 * uv[..., 1] / 479  # the table slopes from 0.9 m to 0.7 m down the image
    assert np.abs(kp[:, :2, 2] - (table_z[:, :2] - 0.05)).max() < 0.01  # object tops: 5 cm above the table
    assert np.allclose(kp[..., 0], (uv[..., 0] - 320) * kp[..., 2] / 600, atol=1e-3)
    card = (dst / "README.md").read_text()
    assert "--intrinsics" in card and f"`{FRONT}_depth`" in card and (dst / "p3po" / "annotation.png").is_file()


def test_forward_decoding_matches_lerobots_decoder(so101):
    """dataset/frames.py decodes colour video itself (PyAV, one forward pass): the frames must be
    exactly those LeRobot's own reader gives, on a later episode of the concatenated file too."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.dataset.frames import episode_bounds, episode_frames

    _, src, _ = so101
    ds = LeRobotDataset(REPO, root=src)
    picked = [0, 17, LENGTH - 1]
    mine, _ = episode_frames(ds, 1, WRIST, frames=picked)
    lo, _ = episode_bounds(ds, 1)
    theirs = np.stack([(ds[lo + f][WRIST].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for f in picked])
    assert np.array_equal(mine, theirs)
