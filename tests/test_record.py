"""`lerobot-p3po record` writes a real LeRobotDataset v3; `lerobot-eval --env.type=xarm` runs it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_p3po.sims.xarm import LANDMARK_NAMES

from helpers import BIN, cli_in_process
from helpers import run as run_cli


def run(cmd: list[str], cwd: Path, timeout: int = 600):
    return run_cli(cmd, timeout, cwd=cwd)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rec") / "xarm_lift"
    r = run([str(BIN / "lerobot-p3po"), "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_lift",
             f"--dataset.root={root}", "--num_episodes=2", "--seed=0"], cwd=root.parent)
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"-> {root}" in r.stdout
    return root


def test_recorded_dataset_reloads_offline_with_documented_features(recorded):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/xarm_lift", root=recorded)
    assert ds.num_episodes == 2 and ds.fps == 15
    feats = ds.meta.features
    for key in ("observation.image", "observation.depth", "observation.state", "action",
                "observation.landmarks_px", "observation.landmarks_visible"):
        assert key in feats, key
    assert feats["observation.depth"]["info"]["is_depth_map"] is True
    k = np.array(feats["observation.image"]["info"]["camera_intrinsics"])
    assert k.shape == (3, 3) and k[0, 0] == pytest.approx(112 / np.tan(np.deg2rad(25)), rel=1e-4)
    assert np.array(feats["observation.image"]["info"]["camera_extrinsics"]).shape == (4, 4)
    assert feats["observation.landmarks_px"]["names"][:2] == [f"{LANDMARK_NAMES[0]}.u", f"{LANDMARK_NAMES[0]}.v"]
    item = ds[10]
    assert item["observation.image"].shape == (3, 224, 224)
    depth_m = item["observation.depth"].numpy() / 1000.0  # LeRobot decodes depth maps in mm
    assert 0.5 < np.median(depth_m) < 4.0
    assert item["task"] == "Lift the object."
    meta = json.loads((recorded / "meta/p3po_record.json").read_text())
    assert meta["episode_seeds"] == [0, 1] and meta["env"]["type"] == "xarm"
    # The last frame of each recorded episode is the expert's final lift.
    last = ds[ds.meta.episodes["dataset_to_index"][0] - 1]
    assert last["observation.state"][3] > 0.3  # gripper closed on the cube


def test_record_in_two_processes_gives_the_same_episodes(recorded, tmp_path):
    """--num_workers=2: interleaved seeds (0, 2 | 1), merged by LeRobot's aggregate_datasets; the
    seed-1 episode is frame for frame the one-process recording's."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "two"
    r = run([str(BIN / "lerobot-p3po"), "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_lift",
             f"--dataset.root={root}", "--num_episodes=3", "--seed=0", "--num_workers=2"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "in 2 processes" in r.stdout and not (tmp_path / "two.workers").exists()
    meta = json.loads((root / "meta/p3po_record.json").read_text())
    assert meta["episode_seeds"] == [0, 2, 1]
    two, one = LeRobotDataset("local/xarm_lift", root=root), LeRobotDataset("local/xarm_lift", root=recorded)
    assert two.num_episodes == 3
    a0, b0 = int(one.meta.episodes["dataset_from_index"][1]), int(two.meta.episodes["dataset_from_index"][2])
    n = int(one.meta.episodes["length"][1])
    assert int(two.meta.episodes["length"][2]) == n
    for i in (0, n // 2, n - 1):
        x, y = one[a0 + i], two[b0 + i]
        for key in ("observation.state", "action", "observation.landmarks_px", "observation.image"):
            np.testing.assert_array_equal(x[key].numpy(), y[key].numpy(), err_msg=f"{key} frame {i}")
        assert int(y["episode_index"]) == 2 and int(y["frame_index"]) == i


def test_record_refuses_to_overwrite(recorded):
    r = run([str(BIN / "lerobot-p3po"), "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_lift",
             f"--dataset.root={recorded}", "--num_episodes=1"], cwd=recorded.parent)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"error: {recorded} already exists: choose another --dataset.root or pass --dataset.overwrite=true"
    ]


def test_record_bad_variant_is_one_line(tmp_path, capfd):
    def record(*flags):
        return cli_in_process(capfd, ["record", "--env.type=xarm", f"--dataset.root={tmp_path / 'x'}", *flags])

    r = record("--env.cube_half_size=0.5", "--num_episodes=1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "cube_half_size" in r.stderr and not (tmp_path / "x").exists()
    r = record("--num_workers=0")
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [
        "error: --num_workers and --seed_stride must be at least 1"]
    r = record("--env.depth_image=true", "--num_episodes=1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--env.depth_image=true is a view for image policies" in r.stderr and not (tmp_path / "x").exists()


@pytest.mark.slow
def test_image_baseline_datasets_and_rgbd_act_train_and_eval(recorded, tmp_path):
    """The image baselines' sets (benchmarks/make_image_dataset.py): RGB + state only, and RGB-D with
    the depth as a second camera made by the env's own depth_image; a small ACT trained two steps on
    the RGB-D set with the real lerobot-train, then the real lerobot-eval --env.type=xarm
    --env.depth_image=true runs one (short) episode in our sim."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.sims.xarm import XarmLiftEnv
    from lerobot_p3po.sims.xarm.env import depth_image

    script = Path(__file__).parents[1] / "benchmarks" / "make_image_dataset.py"
    for flags, name in (([], "rgb"), (["--depth_image"], "rgbd")):
        r = run([BIN / "python", script, recorded, tmp_path / name, *flags], cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
    rgb = json.loads((tmp_path / "rgb" / "meta" / "info.json").read_text())["features"]
    assert "observation.image" in rgb and not any(k.startswith(("observation.depth", "observation.landmarks"))
                                                   for k in rgb)
    ds = LeRobotDataset("local/xarm_lift_rgbd", root=tmp_path / "rgbd")
    assert {k for k in ds.meta.features if k.startswith("observation.")} == {
        "observation.images.front", "observation.images.depth", "observation.state"}
    assert ds.meta.total_episodes == 2 and ds.meta.total_frames == LeRobotDataset(
        "local/xarm_lift", root=recorded).meta.total_frames
    env = XarmLiftEnv(depth_image=True)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    np.testing.assert_array_equal(obs["pixels"]["depth"], depth_image(obs["depth"]))
    first = (ds[0]["observation.images.depth"].numpy().transpose(1, 2, 0) * 255).round()
    assert np.abs(first - obs["pixels"]["depth"]).mean() < 2.0  # a video round trip of the same frame

    out = tmp_path / "act"
    r = run([str(BIN / "lerobot-train"), "--policy.type=act", "--dataset.repo_id=local/xarm_lift_rgbd",
             f"--dataset.root={tmp_path / 'rgbd'}", "--policy.device=cpu", "--policy.push_to_hub=false",
             "--wandb.enable=false", "--policy.pretrained_backbone_weights=null", "--policy.dim_model=32",
             "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", "--policy.dim_feedforward=64",
             "--policy.use_vae=false", "--policy.chunk_size=5", "--policy.n_action_steps=5",
             "--steps=2", "--batch_size=2", "--num_workers=0", "--env_eval_freq=0", "--save_freq=2",
             f"--output_dir={out}"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    r = run([str(BIN / "lerobot-eval"), f"--policy.path={ckpt}", "--env.type=xarm", "--env.depth_image=true",
             "--env.episode_length=12", "--eval.n_episodes=1", "--eval.batch_size=1", "--policy.device=cpu",
             f"--output_dir={tmp_path / 'eval'}"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


@pytest.mark.parametrize("flag", ["--env.num_distractors=abc", "--no_such_flag=1"])
def test_bad_flags_are_one_line(tmp_path, flag):
    r = run([str(BIN / "lerobot-p3po"), "record", "--env.type=xarm", f"--dataset.root={tmp_path / 'x'}", flag],
            cwd=tmp_path)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "--help" in last
    assert not any(line.startswith("usage:") for line in r.stderr.splitlines())


def test_recorded_extrinsics_are_the_env_camera_pose(recorded):
    from lerobot_p3po.sims.xarm import XarmLiftEnv

    info = json.loads((recorded / "meta" / "info.json").read_text())
    t = np.array(info["features"]["observation.image"]["info"]["camera_extrinsics"])
    env = XarmLiftEnv(render_depth=False)
    np.testing.assert_allclose(t, env.world_from_camera, atol=1e-5)
    env.close()
