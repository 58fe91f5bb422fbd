"""`lerobot-p3po propagate` end to end on a small real dataset (2 short sim episodes, video + depth),
then `score-keypoints` and `visualize` on its output."""

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from lerobot_p3po.processors import propagate as prop

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.columns import read_columns
from lerobot_p3po.cli import main as cli
from lerobot_p3po.sims.xarm.expert import run_expert_episode
from lerobot_p3po.sims.xarm import XarmEnv
from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES
from lerobot_p3po.errors import P3POError
from lerobot_p3po.sims.record import _frame, dataset_features, open_sim

NAMES = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip"]
STEPS = 40


def make_dataset(root: Path, seeds=(0, 1), steps: int = STEPS) -> Path:
    """A LeRobotDataset written the way `lerobot-p3po record` writes it (short episodes)."""
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    sim = open_sim(XarmEnv())
    env = sim.env
    env.reset(seed=seeds[0])  # the camera pose (extrinsics) exists once the model has been stepped
    try:
        ds = LeRobotDataset.create(repo_id="local/src", fps=15, features=dataset_features(sim, True), root=root,
                                   robot_type="xarm7", use_videos=True,
                                   depth_encoder=DepthEncoderConfig(depth_min=0.1, depth_max=env.depth_far))
        for s in seeds:
            run_expert_episode(env, s, steps, lambda o, a: ds.add_frame(_frame(o, a, env.task_description, sim)))
            ds.save_episode()
        ds.finalize()
    finally:
        env.close()
    return root


def tree_hash(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def landmark_annotation(src: Path, names=NAMES) -> Annotation:
    """The annotation a person would click, from the sim's ground truth on episode 0, frame 0."""
    import pyarrow.parquet as pq
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    row = pq.read_table(sorted((src / "data").glob("*/*.parquet"))[0]).slice(0, 1).to_pylist()[0]
    lm = np.asarray(row["observation.landmarks_px"], np.float32).reshape(-1, 2)
    img = LeRobotDataset("local/src", root=src)[0]["observation.image"]
    img = (img.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    pts = [lm[LANDMARK_NAMES.index(n)].tolist() for n in names]
    return Annotation(points=pts, labels=list(names), image_size=[224, 224], source_repo_id="local/src",
                      landmarks=list(names), image=img)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    base = tmp_path_factory.mktemp("prop")
    src = make_dataset(base / "src")
    ann_path = landmark_annotation(src).save(base / "ann" / "annotation.json")
    return base, src, ann_path


def args(src, ann, dst, *extra):
    return ["--dataset.repo_id=local/src", f"--dataset.root={src}", f"--annotation={ann}",
            "--output.repo_id=local/dst", f"--output.root={dst}", *extra]


@pytest.fixture(scope="module")
def propagated(work):
    base, src, ann = work
    before = tree_hash(src)
    dst = base / "dst"
    prop.main(args(src, ann, dst))
    assert tree_hash(src) == before, "the source dataset was modified"
    return dst


def test_new_columns_stats_and_info(work, propagated):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    dst = propagated
    info = json.loads((dst / "meta" / "info.json").read_text())
    feats = info["features"]
    k = len(NAMES)
    assert feats[prop.KEYPOINTS]["shape"] == [3 * k] and feats[prop.KEYPOINTS]["names"][:3] == [
        "object_top_center.x", "object_top_center.y", "object_top_center.z"]
    assert feats[prop.KEYPOINTS_2D]["shape"] == [2 * k] and feats[prop.KEYPOINTS_VISIBLE]["shape"] == [k]
    kinfo = feats[prop.KEYPOINTS]["info"]
    ann = Annotation.from_dict(kinfo["p3po_annotation"])
    assert ann.labels == NAMES and ann.image is not None and ann.image.shape == (224, 224, 3)
    assert kinfo["p3po_pipeline"]["correspondence"] == "classical" and kinfo["p3po_pipeline"]["depth"] == "dataset"
    assert "observation.image" in feats and "observation.depth" in feats  # not points-only
    # Where the points start in these episodes: the median and spread of their first-frame positions.
    first = read_columns(dst, [prop.KEYPOINTS_2D, "frame_index"])
    first = first[prop.KEYPOINTS_2D][first["frame_index"] == 0].reshape(2, k, 2)
    assert ann.starts == prop.starts_of(first) and len(ann.starts) == k
    np.testing.assert_allclose(np.array(ann.starts)[:, :2], first.mean(0), atol=0.01)  # the median of two
    np.testing.assert_allclose(np.array(ann.starts)[:, 2], np.linalg.norm(first[0] - first[1], axis=1) / 2, atol=0.01)
    assert Annotation.load(dst / "p3po" / "annotation.json").starts == ann.starts
    stats = json.loads((dst / "meta" / "stats.json").read_text())
    for key in (prop.KEYPOINTS, prop.KEYPOINTS_2D, prop.KEYPOINTS_VISIBLE):
        assert len(stats[key]["mean"]) == feats[key]["shape"][0]
    ds = LeRobotDataset("local/dst", root=dst)
    assert len(ds) == 2 * STEPS
    item = ds[STEPS + 3]
    kp = item[prop.KEYPOINTS].numpy().reshape(k, 3)
    assert np.all((kp[:, 2] > 0.5) & (kp[:, 2] < 2.0)), kp  # metres in front of the camera
    assert np.allclose(stats[prop.KEYPOINTS]["mean"][2], 1.0, atol=0.3)
    assert (dst / "README.md").read_text().count(prop.KEYPOINTS) >= 1
    assert not (dst.parent / (dst.name + ".partial")).exists()


def test_points_close_to_ground_truth(propagated):
    from lerobot_p3po.scoring import score

    res = score(propagated)
    assert res["overall"]["median_px"] < 2.5 and res["overall"]["within5"] > 0.9, res["overall"]


def test_score_keypoints_last_line(propagated, capsys):
    assert cli(["score-keypoints", f"--dataset.root={propagated}"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    fields = last.split()
    assert fields[0] == "overall:"
    assert [f.split("=")[0] for f in fields[1:]] == ["median_px", "p90_px", "within3", "within5", "within8",
                                                     "delta_avg", "oa", "aj"]
    assert all(float(f.split("=")[1]) >= 0 for f in fields[1:])


def test_visualize_writes_a_playable_mp4(propagated, tmp_path):
    import av

    out = tmp_path / "ep1.mp4"
    assert cli(["visualize", f"--dataset.root={propagated}", "--episode=1", f"--output={out}"]) == 0
    with av.open(str(out)) as f:
        frames = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
    assert len(frames) == STEPS and frames[0].shape[0] >= 224


def test_same_input_same_output_and_points_only(work, propagated):
    base, src, ann = work
    again = base / "again_points_only"
    prop.main(args(src, ann, again, "--output.points_only=true"))
    info = json.loads((again / "meta" / "info.json").read_text())
    assert not any(f["dtype"] in ("video", "image") for f in info["features"].values())
    assert not (again / "videos").exists()
    a = tree_hash(propagated / "data")
    b = tree_hash(again / "data")
    assert a == b  # identical keypoint columns (points-only keeps every non-visual column)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    item = LeRobotDataset("local/dst", root=again)[0]
    assert "observation.image" not in item and prop.KEYPOINTS in item


def test_resume_after_interruption(work, propagated, monkeypatch):
    base, src, ann = work
    dst = base / "resumed"
    real = prop.propagate_episode
    calls = []

    def interrupted(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **kw)

    monkeypatch.setattr(prop, "propagate_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        prop.main(args(src, ann, dst))
    assert not dst.exists() and len(list((base / "resumed.partial" / "episodes").glob("*.npz"))) == 1
    calls.clear()
    monkeypatch.setattr(prop, "propagate_episode", lambda *a, **kw: (calls.append(1), real(*a, **kw))[1])
    prop.main(args(src, ann, dst))
    assert len(calls) == 1  # only the unfinished episode ran again
    assert tree_hash(dst / "data") == tree_hash(propagated / "data")


def _one_line_error(argv, match):
    with pytest.raises(P3POError, match=match) as e:
        prop.main(argv)
    assert "\n" not in str(e.value)


def _annotation_variant(base: Path, ann_path: Path, name: str, **change) -> Path:
    d = json.loads(ann_path.read_text())
    d.update(change)
    out = base / name / "annotation.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(ann_path.with_suffix(".png"), out.with_suffix(".png"))
    out.write_text(json.dumps(d))
    return out


@pytest.mark.parametrize(
    "change,match",
    [
        ({"points": [[300.0, 10.0], [20, 20], [30, 30], [40, 40]]}, "outside"),
        ({"points": [], "labels": []}, "no points"),
        ({"points": [[50.0, 50.0], [50.0, 50.0], [30, 30], [40, 40]]}, "same pixel"),
    ],
    ids=["outside", "empty", "duplicate"],
)
def test_bad_annotations(work, tmp_path, change, match):
    _, src, ann = work
    before = tree_hash(src)
    bad = _annotation_variant(tmp_path, ann, "bad", **change)
    _one_line_error(args(src, bad, tmp_path / "out"), match)
    assert not (tmp_path / "out").exists() and tree_hash(src) == before


def test_annotation_at_another_image_size(work, tmp_path):
    _, src, ann_path = work
    ann = Annotation.load(ann_path)
    small = Annotation(points=[[p[0] / 2, p[1] / 2] for p in ann.points], labels=ann.labels, image_size=[112, 112],
                       image=ann.image[::2, ::2].copy())
    path = small.save(tmp_path / "small" / "annotation.json")
    _one_line_error(args(src, path, tmp_path / "out"), "112x112")


def test_bad_dataset_inputs(work, propagated, tmp_path):
    _, src, ann = work
    before = tree_hash(src)
    _one_line_error(args(src, ann, tmp_path / "o1", "--camera=observation.nope"), "no camera 'observation.nope'")
    _one_line_error(args(src, ann, propagated), "already exists")
    _one_line_error(args(tmp_path / "nowhere", ann, tmp_path / "o2"), "not a LeRobot dataset")
    # A dataset without depth (points-only copy keeps no video at all: use a copy without depth).
    nodepth = tmp_path / "nodepth"
    shutil.copytree(src, nodepth)
    info = json.loads((nodepth / "meta" / "info.json").read_text())
    info["features"].pop("observation.depth")
    (nodepth / "meta" / "info.json").write_text(json.dumps(info))
    _one_line_error(args(nodepth, ann, tmp_path / "o3"), "no depth column")
    # No intrinsics in the camera's info: lifting is impossible, 2D (--depth=none) is not.
    nointr = tmp_path / "nointr"
    shutil.copytree(src, nointr)
    info = json.loads((nointr / "meta" / "info.json").read_text())
    info["features"]["observation.image"]["info"].pop("camera_intrinsics")
    (nointr / "meta" / "info.json").write_text(json.dumps(info))
    _one_line_error(args(nointr, ann, tmp_path / "o4"), "intrinsics")
    _one_line_error(args(src, ann, tmp_path / "o5", "--depth=bogus"), "unknown --depth")
    noext = tmp_path / "noext"
    shutil.copytree(src, noext)
    info = json.loads((noext / "meta" / "info.json").read_text())
    info["features"]["observation.image"]["info"]["camera_extrinsics"] = np.diag([0, 0, 0, 1.0]).tolist()
    (noext / "meta" / "info.json").write_text(json.dumps(info))
    _one_line_error(args(noext, ann, tmp_path / "o6", "--frame=world"), "not a rigid")
    assert tree_hash(src) == before


def test_world_frame(work, propagated, tmp_path):
    from lerobot_p3po import geometry

    _, src, ann = work
    dst = tmp_path / "world"
    prop.main(args(src, ann, dst, "--frame=world", "--output.points_only=true"))
    import pyarrow.parquet as pq

    cam = np.stack(pq.read_table(sorted((propagated / "data").glob("*/*.parquet"))[0])[prop.KEYPOINTS].to_numpy(
        zero_copy_only=False))
    world = np.stack(pq.read_table(sorted((dst / "data").glob("*/*.parquet"))[0])[prop.KEYPOINTS].to_numpy(
        zero_copy_only=False))
    info = json.loads((src / "meta" / "info.json").read_text())
    t = np.asarray(info["features"]["observation.image"]["info"]["camera_extrinsics"])
    back = geometry.camera_to_world(cam.reshape(-1, 3), t).reshape(world.shape)
    assert np.allclose(back, world, atol=1e-4)
    # The cube sits on the table: its top centre ~ table top + cube size in world z.
    assert 0.55 < world[0, 2] < 0.65


def test_oracle_dataset_holds_ground_truth(propagated, tmp_path):
    """benchmarks/make_oracle_dataset.py: keypoints become the recorded 3D landmarks, stats follow."""
    import importlib.util

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    path = Path(__file__).parents[1] / "benchmarks" / "make_oracle_dataset.py"
    spec = importlib.util.spec_from_file_location("make_oracle_dataset", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    dst = tmp_path / "oracle"
    mod.main(propagated, dst)
    ds = LeRobotDataset("local/oracle", root=dst).hf_dataset.with_format("numpy")
    idx = [LANDMARK_NAMES.index(n) for n in NAMES]
    truth = np.asarray(ds["observation.landmarks_3d"]).reshape(len(ds), -1, 3)[:, idx]
    got = np.asarray(ds[prop.KEYPOINTS]).reshape(len(ds), -1, 3)
    np.testing.assert_allclose(got, truth, atol=1e-6)
    src = LeRobotDataset("local/dst", root=propagated).hf_dataset.with_format("numpy")
    assert np.abs(got - np.asarray(src[prop.KEYPOINTS]).reshape(got.shape)).max() > 1e-3  # it was replaced
    stats = json.loads((dst / "meta" / "stats.json").read_text())[prop.KEYPOINTS]
    np.testing.assert_allclose(stats["mean"], got.reshape(len(ds), -1).mean(0), atol=1e-5)
    info = json.loads((dst / "meta" / "info.json").read_text())["features"][prop.KEYPOINTS]["info"]
    assert info["p3po_annotation"]["landmarks"] == NAMES  # the policy still gets its annotation


def test_points_lift_close_to_the_ground_truth_3d(propagated):
    """Each point's 3D keypoint against the sim's exact landmark: the fingertip behind the other
    finger's edge used to take the nearer surface's depth (7 cm off); a point on a depth edge now
    keeps the surface of its object."""
    import pyarrow.parquet as pq

    t = pq.read_table(sorted((propagated / "data").glob("*/*.parquet"))).to_pandas()
    kp = np.stack(t[prop.KEYPOINTS].values).reshape(len(t), -1, 3)
    gt = np.stack(t["observation.landmarks_3d"].values).reshape(len(t), -1, 3)
    gt = gt[:, [LANDMARK_NAMES.index(n) for n in NAMES]]
    err = np.median(np.linalg.norm(kp - gt, axis=-1), axis=0)
    assert (err < 0.02).all(), dict(zip(NAMES, err.round(3), strict=True))


def test_deep_backend_without_weights_fails_before_any_output(work, tmp_path):
    """Offline, a DIFT model that is nowhere: one line of at most 200 characters, nothing written."""
    from helpers import BIN, run

    _, src, ann = work
    dst = tmp_path / "deep"
    r = run([BIN / "lerobot-p3po", "propagate", *args(src, ann, dst, "--correspondence=dift",
                                                        "--dift.model_id=nobody/no-such-model")], timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) <= 200, lines
    assert "nobody/no-such-model" in lines[0] and "Traceback" not in r.stderr
    assert not dst.exists() and not dst.with_name(dst.name + ".partial").exists()


def test_annotate_measures_top_faces_and_propagate_puts_points_on_them(work, tmp_path):
    """`annotate --from_landmarks` on a dataset with depth keeps the object points' places on the
    cube's top face; propagated with them the object's 3D points are nearer the sim's landmarks than
    with --top_faces=false, and the choice is saved with the keypoints."""
    import pyarrow.parquet as pq

    from lerobot_p3po.annotation import page as annotate

    _, src, _ = work
    ann_path = tmp_path / "faces.json"
    annotate.main(["--dataset.repo_id=local/src", f"--dataset.root={src}", f"--output={ann_path}",
                   f"--from_landmarks={','.join(NAMES)}"])
    ann = Annotation.load(ann_path)
    faces = ann.top_face
    assert faces is not None and all(f is not None for f in faces[:3]) and faces[3] is None  # not the fingertip
    assert ann.top_face_world  # the recording has the camera's extrinsics: corners named after the world's axes
    err = {}
    for flag in ("--top_faces=true", "--top_faces=false"):
        dst = tmp_path / flag[-5:]
        prop.main(args(src, ann_path, dst, flag, "--output.points_only=true"))
        t = pq.read_table(sorted((dst / "data").glob("*/*.parquet"))).to_pandas()
        kp = np.stack(t[prop.KEYPOINTS].values).reshape(len(t), -1, 3)[:, :3]
        gt = np.stack(t["observation.landmarks_3d"].values).reshape(len(t), -1, 3)
        gt = gt[:, [LANDMARK_NAMES.index(n) for n in NAMES[:3]]]
        err[flag] = float(np.median(np.linalg.norm(kp - gt, axis=-1)))
        info = json.loads((dst / "meta" / "info.json").read_text())
        assert info["features"][prop.KEYPOINTS]["info"]["p3po_pipeline"]["top_faces"] == (flag == "--top_faces=true")
    assert err["--top_faces=true"] < 0.6 * err["--top_faces=false"], err
