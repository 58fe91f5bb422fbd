"""LeRobot's own MetaWorld (`--env.type=metaworld`) installs and runs beside the xArm sim on the
project's MuJoCo (pyproject pins mujoco < 3.17: metaworld 3.0.0 breaks on newer builds), and
MetaWorld's scripted experts, which the recorder will use, solve it."""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from helpers import BIN, cli_in_process, run, run_ok
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_p3po.errors import P3POError
from lerobot_p3po.sims.record import RECORD_META

pytest.importorskip("metaworld", reason="the [metaworld] extra (make test installs it)")


def test_mujoco_is_one_both_sims_run_on():
    major, minor = (int(x) for x in mujoco.__version__.split(".")[:2])
    assert (3, 3) <= (major, minor) < (3, 17), mujoco.__version__


def test_lerobots_stock_metaworld_env_builds_and_steps():
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.envs.factory import make_env

    envs = make_env(MetaworldEnv(task="metaworld-pick-place-v3"), n_envs=1)
    vec = envs["metaworld-pick-place-v3"][0]
    try:
        obs, _ = vec.reset(seed=[0])
        assert obs["pixels"].shape == (1, 480, 480, 3) and obs["agent_pos"].shape == (1, 4)
        first = obs["pixels"].copy()
        obs, *_ = vec.step(np.zeros((1, 4), np.float32))
        assert obs["pixels"].shape == first.shape
        again, _ = vec.reset(seed=[0])  # seeded resets are reproducible (the recorder relies on it)
        np.testing.assert_array_equal(again["pixels"], first)
    finally:
        vec.close()


@pytest.mark.parametrize("task", ["pick-place-v3", "drawer-open-v3", "button-press-topdown-v3"])
def test_metaworlds_scripted_expert_solves_the_task(task):
    """Through LeRobot's own wrapper (its object positions follow the seed), on the raw MetaWorld
    observation the wrapper drops: the expert's input."""
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING, MetaworldEnv

    wrapper = MetaworldEnv(task=task)
    wrapper.reset(seed=1)
    raw_env = wrapper._env
    expert = TASK_POLICY_MAPPING[task]()
    raw, _ = raw_env.reset(seed=1)
    for _ in range(500):
        raw, _, _, _, info = raw_env.step(np.clip(expert.get_action(raw), -1, 1))
        if info.get("success"):
            break
    assert info.get("success"), f"{task}: the expert did not succeed in 500 steps"


# ---- the recorder on LeRobot's stock env and on the depth variant ----------------------------------
TASK = "metaworld-pick-place-v3"


@pytest.fixture(scope="module")
def stock(tmp_path_factory):
    """Two expert episodes of LeRobot's own env (480 px), lossless images (pixel comparisons)."""
    root = tmp_path_factory.mktemp("mw") / "stock"
    run_ok([BIN / "lerobot-p3po", "record", "--env.type=metaworld", f"--env.task={TASK}",
            "--dataset.repo_id=local/mw_stock", f"--dataset.root={root}", "--num_episodes=2", "--seed=7",
            "--dataset.use_videos=false"], timeout=240)
    return root


def test_recorded_frames_are_what_lerobot_eval_feeds(stock):
    """Episode 0 (seed 7): its first frame is LeRobot's env's first observation for seed 7, as
    lerobot-eval preprocesses it, and replaying its actions in LeRobot's env reproduces every
    recorded state and ends in MetaWorld's success."""
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import preprocess_observation

    ds = LeRobotDataset("local/mw_stock", root=stock)
    meta = json.loads((stock / RECORD_META).read_text())
    assert meta["episode_seeds"] == [7, 8] and meta["env"]["type"] == "metaworld"
    assert ds.meta.fps == 80 and tuple(ds.meta.features["observation.image"]["shape"]) == (480, 480, 3)
    names = ds.meta.features["observation.landmarks_visible"]["names"]
    assert names == ["hand", "left_pad", "right_pad", "object", "goal"]  # pick-place has no object_2
    lo, hi = int(ds.meta.episodes["dataset_from_index"][0]), int(ds.meta.episodes["dataset_to_index"][0])
    vec = make_env(MetaworldEnv(task=TASK), n_envs=1)[TASK][0]
    try:
        obs = preprocess_observation(vec.reset(seed=[7])[0])
        first = ds[lo]
        assert torch.equal(obs["observation.image"][0], first["observation.image"])  # pixel for pixel
        assert torch.equal(obs["observation.state"][0], first["observation.state"])
        for i in range(lo, hi):
            obs, _, terminated, _, info = vec.step(ds[i]["action"][None].numpy())
            if i + 1 < hi:
                want = ds[i + 1]["observation.state"]
                assert torch.allclose(preprocess_observation(obs)["observation.state"][0], want, atol=1e-5), i
        assert terminated[0] and info["final_info"]["is_success"][0]
    finally:
        vec.close()


def test_depth_variant_geometry_agrees_with_its_renderer():
    """The depth image, unprojected with the env's intrinsics and extrinsics at the object's pixel,
    lands on the object (MetaWorld's own position): flips, conventions and depth units agree."""
    from lerobot_p3po import geometry
    from lerobot_p3po.sims.metaworld.env import LANDMARK_NAMES, MetaworldSim

    env = MetaworldSim(TASK, 224, 224, with_depth=True, fresh_first_frame=True)
    try:
        obs, _ = env.reset(seed=3)
        k = obs["camera_intrinsics"].reshape(3, 3).astype(np.float64)
        t = obs["camera_extrinsics"].reshape(4, 4).astype(np.float64)
        i = LANDMARK_NAMES.index("object")
        u, v = obs["landmarks_px"].reshape(-1, 2)[i]
        z = float(obs["depth"][int(round(v)), int(round(u)), 0])
        seen = geometry.camera_to_world(geometry.unproject(np.array([[u, v]]), np.array([z]), k), t)[0]
        assert np.linalg.norm(seen - env.landmarks_world()[i]) < 0.03  # the puck's front surface
        assert obs["landmarks_visible"][LANDMARK_NAMES.index("object_2")] == 0  # pick-place has none
        assert np.isnan(obs["landmarks_px"].reshape(-1, 2)[LANDMARK_NAMES.index("object_2")]).all()
    finally:
        env.close()


def test_depth_variant_renders_its_reset_frame_after_the_kinematics():
    """LeRobot's reset frame shows the drawer where the last episode had it; the variant's does not."""
    import mujoco

    from lerobot_p3po.sims.metaworld.env import MetaworldSim

    for fresh in (False, True):
        env = MetaworldSim("metaworld-drawer-open-v3", 96, 96, fresh_first_frame=fresh)
        try:
            obs, _ = env.reset(seed=1)
            mujoco.mj_forward(env._env.model, env._env.data)
            again = env._format_raw_obs(env.raw_obs)["pixels"]
            assert np.array_equal(obs["pixels"], again) == fresh
        finally:
            env.close()


@pytest.mark.parametrize(("args", "message"), [
    (["--env.type=metaworld_rgbd", "--env.task=metaworld-fly-v3"], "unknown MetaWorld task 'metaworld-fly-v3'"),
    (["--env.type=metaworld", "--env.task=metaworld-push-v2"], "unknown MetaWorld task 'metaworld-push-v2'"),
])
def test_unknown_task_is_one_line(tmp_path, capfd, args, message):
    r = cli_in_process(capfd, ["record", *args, f"--dataset.root={tmp_path / 'x'}", "--num_episodes=1"])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr[-2000:]
    assert not (tmp_path / "x").exists()


def test_missing_metaworld_is_one_line(tmp_path):
    code = ("import sys; sys.modules['metaworld'] = None; from lerobot_p3po.cli import main; "
            f"sys.exit(main(['record', '--env.type=metaworld_rgbd', '--dataset.root={tmp_path / 'x'}']))")
    r = run([sys.executable, "-c", code])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "pip install 'lerobot-p3po[metaworld]'" in lines[0], r.stderr


def test_from_landmarks_names_only_the_tasks_landmarks(stock, tmp_path):
    r = run([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/mw_stock", f"--dataset.root={stock}",
             "--from_landmarks=object,object_2", f"--output={tmp_path / 'a.json'}"])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "object_2" in lines[0] and "goal" in lines[0], r.stderr
    run_ok([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/mw_stock", f"--dataset.root={stock}",
            "--from_landmarks=object,goal,left_pad,right_pad", f"--output={tmp_path / 'a.json'}"])
    ann = json.loads((tmp_path / "a.json").read_text())
    assert ann["object_ids"] == [0, 1, 2, 3]  # the puck, the goal marker and each finger move on their own


# ---- P3-PO end to end: 2D on the stock env, 3D on the depth variant ---------------------------------
def _annotate_propagate_train(src: Path, tmp: Path, depth: str) -> Path:
    ann, kp, out = tmp / "ann.json", tmp / "kp", tmp / "train"
    run_ok([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/mw", f"--dataset.root={src}",
            "--from_landmarks=object,goal,left_pad,right_pad", f"--output={ann}"])
    run_ok([BIN / "lerobot-p3po", "propagate", "--dataset.repo_id=local/mw", f"--dataset.root={src}",
            f"--annotation={ann}", f"--depth={depth}", "--output.repo_id=local/mw_kp", f"--output.root={kp}",
            "--output.points_only=true"], timeout=240)
    score = run_ok([BIN / "lerobot-p3po", "score-keypoints", f"--dataset.root={kp}"]).stdout
    assert "point goal (goal)" in score  # every annotated point is scored against its landmark
    run_ok([BIN / "lerobot-train", "--policy.type=p3po", "--dataset.repo_id=local/mw_kp", f"--dataset.root={kp}",
            "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false", "--steps=10",
            "--batch_size=8", "--num_workers=0", "--save_freq=10", "--policy.dim_model=64", f"--output_dir={out}"],
           timeout=240)
    return out / "checkpoints" / "last" / "pretrained_model"


def _eval_one(ckpt: Path, out: Path, env_flags: list[str]) -> dict:
    run_ok([BIN / "lerobot-eval", f"--policy.path={ckpt}", *env_flags, f"--env.task={TASK}", "--eval.n_episodes=1",
            "--eval.batch_size=1", "--policy.device=cpu", f"--output_dir={out}"], timeout=400)
    return json.loads((out / "eval_info.json").read_text())["overall"]


def _rollout_briefly(ckpt: Path, steps: int) -> torch.Tensor:
    """lerobot-eval's own pieces (LeRobot's env, policy and processor factories, its rollout loop) on
    LeRobot's stock env for one episode cut at `steps`; its actions. LeRobot's MetaWorld wrapper fixes
    every episode at 500 steps whatever --env.episode_length says (135 s at 480 px with online keypoints
    here), so the stock env is not run through the CLI; the depth variant's test below is."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.scripts.lerobot_eval import rollout

    import lerobot_policy_p3po  # noqa: F401  (registers p3po, as lerobot-eval's plugin discovery does)

    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.pretrained_path, cfg.device = ckpt, "cpu"
    env_cfg = MetaworldEnv(task=TASK)
    vec = make_env(env_cfg, n_envs=1)[TASK][0]
    try:
        vec.set_attr("_max_episode_steps", steps)  # the rollout loop's bound (env.call("_max_episode_steps"))
        policy = make_policy(cfg=cfg, env_cfg=env_cfg).eval()
        pre, post = make_pre_post_processors(policy_cfg=cfg, pretrained_path=str(ckpt),
                                             preprocessor_overrides={"device_processor": {"device": "cpu"}})
        env_pre, env_post = make_env_pre_post_processors(env_cfg=env_cfg, policy_cfg=cfg)
        amp = torch.autocast(device_type="cpu") if cfg.use_amp else contextlib.nullcontext()  # as lerobot-eval
        with torch.no_grad(), amp:
            return rollout(vec, policy, env_pre, env_post, pre, post, seeds=[0])["action"]
    finally:
        vec.close()


@pytest.mark.slow
def test_2d_p3po_trains_and_evaluates_on_lerobots_stock_env(stock, tmp_path):
    """Keypoints with --depth=none are pixels (z = 0); the policy computes them online from the stock
    env's observation.image alone (no depth, no calibration: LeRobot's env has neither)."""
    ckpt = _annotate_propagate_train(stock, tmp_path, "none")
    kp = LeRobotDataset("local/mw_kp", root=tmp_path / "kp")
    xyz = np.stack(kp.hf_dataset["observation.keypoints"]).reshape(len(kp), -1, 3)
    assert (xyz[..., 2] == 0).all() and xyz[..., :2].max() > 200  # pixels of the 480 px image
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["pipeline"]["depth"] == "none" and cfg["history_stride"] == 27  # 3 s at 80 fps
    actions = _rollout_briefly(ckpt, steps=30)  # lerobot-eval's loop on LeRobot's own env, 30 steps
    assert actions.shape == (1, 30, 4) and torch.isfinite(actions).all()


@pytest.mark.slow
def test_3d_p3po_trains_and_evaluates_on_the_depth_variant(tmp_path):
    src = tmp_path / "rgbd"
    run_ok([BIN / "lerobot-p3po", "record", "--env.type=metaworld_rgbd", f"--env.task={TASK}",
            "--env.observation_height=96", "--env.observation_width=96", "--dataset.repo_id=local/mw",
            f"--dataset.root={src}", "--num_episodes=2", "--seed=0"], timeout=240)
    ckpt = _annotate_propagate_train(src, tmp_path, "dataset")
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["pipeline"]["depth"] == "dataset" and cfg["annotation"]["image_size"] == [96, 96]
    overall = _eval_one(ckpt, tmp_path / "eval", ["--env.type=metaworld_rgbd", "--env.observation_height=96",
                                                  "--env.observation_width=96", "--env.episode_length=40"])
    assert overall["n_episodes"] == 1


def test_landmark_oracle_reads_metaworlds_ground_truth():
    """--policy.keypoints_source=landmarks on MetaWorld: the annotated landmarks' positions from the
    env's full landmark vector, whichever subset the dataset's columns hold."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_p3po.annotation import Annotation
    from lerobot_p3po.keypoint_source import make_keypoint_source
    from lerobot_p3po.pipeline import PipelineSettings
    from lerobot_p3po.sims.metaworld.env import LANDMARK_NAMES, MetaworldSim

    names = ["goal", "object", "right_pad"]
    env = MetaworldSim(TASK, 64, 64, with_depth=True, fresh_first_frame=True)
    try:
        obs, _ = env.reset(seed=2)
    finally:
        env.close()
    ann = Annotation(points=[[10, 10], [20, 20], [30, 30]], labels=names, image_size=[64, 64], landmarks=names,
                     image=obs["pixels"]).validate()
    source = make_keypoint_source("landmarks", ann, PipelineSettings())
    batch = preprocess_observation({k: v[None] for k, v in obs.items()})
    got = source(batch).reshape(3, 3).numpy()
    want = obs["landmarks_3d"].reshape(-1, 3)[[LANDMARK_NAMES.index(n) for n in names]]
    np.testing.assert_allclose(got, want, atol=1e-6)
    bad = Annotation(points=[[1, 1]], labels=["cube_top_center"], image_size=[64, 64],
                     landmarks=["object_3"], image=obs["pixels"]).validate()
    with pytest.raises(P3POError, match="not one sim.s"):
        make_keypoint_source("landmarks", bad, PipelineSettings())


def test_redetection_recovers_the_goal_marker_that_jumps_after_the_reset_frame(stock, tmp_path):
    """LeRobot's reset frame shows pick-place's goal sphere where the previous episode had it; at the
    first step it jumps (~100 px at 480). Its point is then hidden; re-detection finds it again."""
    from lerobot_p3po.annotation import Annotation
    from lerobot_p3po.dataset.frames import episode_frames
    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    run_ok([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/mw_stock", f"--dataset.root={stock}",
            "--from_landmarks=goal", f"--output={tmp_path / 'a.json'}"])
    ann = Annotation.load(tmp_path / "a.json")
    ds = LeRobotDataset("local/mw_stock", root=stock)
    names = ds.meta.features["observation.landmarks_visible"]["names"]
    lo, hi = int(ds.meta.episodes["dataset_from_index"][0]), int(ds.meta.episodes["dataset_to_index"][0])
    truth = np.stack([ds.hf_dataset[i]["observation.landmarks_px"] for i in range(lo, hi)]).reshape(hi - lo, -1, 2)
    truth = truth[:, names.index("goal")]
    rgb, _ = episode_frames(ds, 0, "observation.image")
    assert np.linalg.norm(truth[1] - truth[0]) > 30  # the marker jumps at the first step
    errors = {}
    for every, settle in ((0, 0), (5, 0), (5, 1)):
        pipe = KeypointPipeline(ann, PipelineSettings(depth="none", redetect_every=every, settle_frames=settle))
        pts = np.stack([pipe(frame, None, None).points_2d[0] for frame in rgb])
        errors[every, settle] = np.linalg.norm(pts - truth, axis=1)
    assert np.median(errors[0, 0][5:]) > 30  # without re-detection the point stays where the marker was
    assert np.median(errors[5, 0][5:]) < 2
    # The settling look (the default) sees the correspondence's marker move since frame 0: found on frame 1.
    assert errors[5, 0][1] > 30 and errors[5, 1][1] < 3 and np.median(errors[5, 1][1:]) < 2, errors[5, 1][:8].round(1)
