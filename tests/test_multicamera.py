"""Several cameras and 2D keypoints, end to end on real parts: `record` with the xArm env's two
cameras, `annotate` on both, MultiCameraPipeline on the frames decoded from that dataset, a keypoint
dataset made with LeRobot's dataset_tools (as `propagate` does), lerobot-train for two steps and one
lerobot-eval episode whose keypoints are computed online on both cameras; the same with 2D points
(--depth=none) on an env that renders no depth.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import BIN, run_ok

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.annotation.page import parse_cameras
from lerobot_p3po.cameras import keys_of
from lerobot_p3po.dataset.columns import INFO_ANNOTATION, INFO_PIPELINE, KEYPOINTS, read_columns, write_column_stats
from lerobot_p3po.errors import P3POError
from lerobot_p3po.pipeline import KeypointPipeline, MultiCameraPipeline, PipelineSettings

REPO, SIZE = "local/xarm_two_cameras", 96
FRONT, SIDE = "observation.images.front", "observation.images.side"
# The side camera (at +x, -y) sees the cube's top and its +x-y corner; the fingertip landmarks are
# chosen facing the front camera.
LANDMARKS = ["object_top_center", "object_top_corner_pp", "left_fingertip", "right_fingertip",
             "object_top_center", "object_top_corner_pm"]
CAMERAS = [FRONT] * 4 + [SIDE] * 2
ENV = ["--env.type=xarm", "--env.cameras=[front,side]", f"--env.observation_height={SIZE}",
       f"--env.observation_width={SIZE}"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two expert episodes with both cameras, and an annotation on both made by `annotate`."""
    tmp = tmp_path_factory.mktemp("two_cameras")
    run_ok([BIN / "lerobot-p3po", "record", *ENV, f"--dataset.repo_id={REPO}", f"--dataset.root={tmp / 'src'}",
            "--num_episodes=2"], timeout=240)
    run_ok([BIN / "lerobot-p3po", "annotate", f"--dataset.repo_id={REPO}", f"--dataset.root={tmp / 'src'}",
            f"--from_landmarks={','.join(LANDMARKS)}", "--cameras=[front,front,front,front,side,side]",
            f"--output={tmp / 'ann.json'}"])
    return tmp, Annotation.load(tmp / "ann.json")


def propagate_episodes(src, ann: Annotation, settings: PipelineSettings):
    """MultiCameraPipeline over every episode of the dataset at `src`: (K, 3) and (K, 2) per frame,
    and the frames' ground-truth pixels of each point (on its camera), in the dataset's row order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.dataset.frames import episode_frames

    ds = LeRobotDataset(REPO, root=src)
    feats = ds.meta.features
    pipe = MultiCameraPipeline(ann, settings)
    calib = {c: feats[c]["info"] for c in ann.camera_names}
    k = {c: np.asarray(calib[c]["camera_intrinsics"]) for c in calib}
    t = {c: np.asarray(calib[c]["camera_extrinsics"]) for c in calib}
    names = [n.rsplit(".", 1)[0] for n in feats[keys_of(FRONT).landmarks_px]["names"][::2]]
    rows = read_columns(src, ["episode_index", *[keys_of(c).landmarks_px for c in ann.camera_names]])
    p3, p2 = [], []
    for ep in range(ds.meta.total_episodes):
        frames = {c: episode_frames(ds, ep, c, keys_of(c).depth if settings.depth == "dataset" else None)
                  for c in ann.camera_names}
        pipe.reset()
        for i in range(len(frames[FRONT][0])):
            fr = pipe({c: f[0][i] for c, f in frames.items()},
                      {c: None if f[1] is None else f[1][i] for c, f in frames.items()}, k, t)
            p3.append(fr.points_3d)
            p2.append(fr.points_2d)
    truth = np.stack([rows[keys_of(c).landmarks_px].reshape(len(p2), -1, 2)[:, names.index(n)]
                      for c, n in zip(ann.point_cameras, ann.landmarks, strict=True)], axis=1)
    return np.stack(p3), np.stack(p2), truth, rows["episode_index"]


def keypoint_dataset(src, dst, ann: Annotation, settings: PipelineSettings, points_3d, eps):
    """The keypoint column added with LeRobot's dataset_tools (what `propagate` writes), videos kept."""
    from lerobot.datasets.dataset_tools import modify_features
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    values = {KEYPOINTS: points_3d.reshape(len(points_3d), -1).astype(np.float32)}
    feats = {KEYPOINTS: {"dtype": "float32", "shape": (3 * ann.num_points,),
                         "names": [f"{n}.{c}" for n in ann.point_names for c in "xyz"],
                         "info": {INFO_ANNOTATION: ann.to_dict(with_image=True),
                                  INFO_PIPELINE: dataclasses.asdict(settings), "cameras": ann.camera_names}}}
    modify_features(LeRobotDataset(REPO, root=src), add_features={KEYPOINTS: (values[KEYPOINTS], feats[KEYPOINTS])},
                    output_dir=dst, repo_id=REPO + "_kp")
    write_column_stats(dst, values, feats, eps)


def train_and_eval(tmp, data, name: str, env_flags: list[str]) -> dict:
    out = tmp / f"train_{name}"
    run_ok([BIN / "lerobot-train", "--policy.type=p3po", f"--dataset.repo_id={REPO}_kp", f"--dataset.root={data}",
            "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--steps=2",
            "--batch_size=4", "--num_workers=0", "--save_freq=2", "--policy.dim_model=32", "--policy.n_layers=1",
            f"--output_dir={out}"], timeout=170)
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    run_ok([BIN / "lerobot-eval", f"--policy.path={ckpt}", *env_flags, "--env.episode_length=15",
            "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
            f"--output_dir={tmp / f'eval_{name}'}"], timeout=170)
    info = json.loads((tmp / f"eval_{name}" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1
    return json.loads((ckpt / "config.json").read_text())


def test_annotation_on_two_cameras(recorded):
    tmp, ann = recorded
    saved = json.loads((tmp / "ann.json").read_text())
    assert saved["version"] == 2 and saved["cameras"] == CAMERAS and (tmp / "ann.side.png").is_file()
    assert ann.point_names[4:] == ["side/object_top_center", "side/object_top_corner_pm"]
    assert ann.object_ids == [0, 0, 1, 1, 2, 2]  # the cube and the gripper; the side camera's cube apart
    assert ann.images[SIDE].shape == (SIZE, SIZE, 3) and ann.for_camera(SIDE).landmarks == LANDMARKS[4:]


def test_pipeline_per_camera_on_recorded_frames(recorded):
    """World-frame 3D points from both cameras: each camera's points follow its own ground truth, and
    a landmark seen by both cameras lifts to the same place in the world."""
    tmp, ann = recorded
    settings = PipelineSettings(frame="world")
    p3, p2, truth, eps = propagate_episodes(tmp / "src", ann, settings)
    err = np.linalg.norm(p2 - truth, axis=-1)
    assert np.median(err) < 1.5, np.median(err, axis=0)
    # object_top_center from the front and from the side, in the world. At 96 px the 5x5 depth window
    # spans ~5 cm of the scene (measured: 2.6 cm depth error on the front camera, 0.8 cm on the side);
    # one camera's pose wrong would put them tens of centimetres apart.
    both = np.linalg.norm(p3[:, 0] - p3[:, 4], axis=-1)
    assert np.median(both) < 0.035, np.median(both)
    # One camera: the same numbers as its own KeypointPipeline.
    front, flat = ann.for_camera(FRONT), PipelineSettings(depth="none")
    one = MultiCameraPipeline(front, flat)({FRONT: ann.image})
    single = KeypointPipeline(front, flat)(ann.image, None, None)
    assert np.array_equal(one.points_3d, single.points_3d) and np.array_equal(one.visible, single.visible)
    keypoint_dataset(tmp / "src", tmp / "kp3d", ann, settings, p3, eps)


@pytest.mark.slow
def test_train_and_eval_on_two_cameras(recorded):
    """lerobot-train on the two-camera keypoints, lerobot-eval with keypoints computed online per camera."""
    tmp, ann = recorded
    if not (tmp / "kp3d").exists():
        settings = PipelineSettings(frame="world")
        p3, _, _, eps = propagate_episodes(tmp / "src", ann, settings)
        keypoint_dataset(tmp / "src", tmp / "kp3d", ann, settings, p3, eps)
    cfg = train_and_eval(tmp, tmp / "kp3d", "3d", ENV)
    assert cfg["annotation"]["cameras"] == CAMERAS and cfg["point_dim"] == 3


@pytest.mark.slow
def test_2d_keypoints_train_and_eval_without_depth(recorded):
    """--depth=none: pixels (u, v, 0) per point; the policy reads 2 values per point, trains, and
    evaluates on an env that renders no depth."""
    tmp, ann = recorded
    settings = PipelineSettings(depth="none")
    p3, p2, _, eps = propagate_episodes(tmp / "src", ann, settings)
    assert np.array_equal(p3[..., :2], p2) and not p3[..., 2].any()
    keypoint_dataset(tmp / "src", tmp / "kp2d", ann, settings, p3, eps)
    cfg = train_and_eval(tmp, tmp / "kp2d", "2d", [*ENV, "--env.render_depth=false"])
    assert cfg["point_dim"] == 2


def test_missing_camera_and_bad_cameras_are_one_line(recorded):
    from lerobot_p3po.keypoint_source import CameraKeypoints

    _, ann = recorded
    source = CameraKeypoints(ann, PipelineSettings(depth="none"))
    with pytest.raises(P3POError, match=r"trained on camera\(s\) .* but the env gives observation.images.front: "
                                        r"make the env render observation.images.side"):
        source({FRONT: torch.zeros(1, 3, SIZE, SIZE)})
    with pytest.raises(P3POError, match="no image from camera"):
        MultiCameraPipeline(ann, PipelineSettings(depth="none"))({FRONT: ann.image})
    with pytest.raises(P3POError, match="camera 'top' is not in the dataset: use one of observation.images.front"):
        parse_cameras("[front, top]", [FRONT, SIDE])  # what annotate --cameras= checks


def test_landmark_oracle_reads_each_points_camera(recorded):
    """The ground-truth source on two cameras, from the env's observation as LeRobot batches it."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_p3po.sims.oracle import LandmarkOracle
    from lerobot_p3po.sims.xarm import LANDMARK_NAMES, XarmLiftEnv

    _, ann = recorded
    env = XarmLiftEnv(observation_height=SIZE, observation_width=SIZE, cameras=["front", "side"])
    try:
        obs, _ = env.reset(seed=5)
    finally:
        env.close()
    batch = preprocess_observation({k: {c: x[None] for c, x in v.items()} if k == "pixels" else v[None]
                                    for k, v in obs.items()})
    got = LandmarkOracle(ann, PipelineSettings(depth="none"))(batch).reshape(-1, 3)
    for k, (c, n) in enumerate(zip(ann.point_cameras, ann.landmarks, strict=True)):
        want = obs[f"landmarks_px.{c.rsplit('.', 1)[-1]}"].reshape(-1, 2)[LANDMARK_NAMES.index(n)]
        np.testing.assert_allclose(got[k, :2].numpy(), want, atol=1e-4)
    world = LandmarkOracle(ann, PipelineSettings(frame="world"))(batch).reshape(-1, 3)
    np.testing.assert_allclose(world[0].numpy(), world[4].numpy(), atol=1e-4)  # one point seen by both cameras


def test_image_baseline_set_of_two_cameras_keeps_both_and_drops_ground_truth(recorded):
    """benchmarks/make_image_dataset.py on a two-camera recording (the two-camera ACT's training set):
    both colour cameras, state and action stay; each camera's depth and ground-truth landmarks go."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tmp, _ = recorded
    src = json.loads((tmp / "src" / "meta" / "info.json").read_text())["features"]
    assert any(k.startswith("observation.landmarks_px.") for k in src)  # there is something to drop
    script = Path(__file__).parents[1] / "benchmarks" / "make_image_dataset.py"
    run_ok([BIN / "python", script, tmp / "src", tmp / "rgb"])
    ds = LeRobotDataset(REPO, root=tmp / "rgb")
    assert {k for k in ds.meta.features if k.startswith("observation.")} == {FRONT, SIDE, "observation.state"}
    assert ds.meta.total_frames == LeRobotDataset(REPO, root=tmp / "src").meta.total_frames
