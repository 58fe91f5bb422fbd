"""P3-PO's training data path: the history it reads from memory equals LeRobot's own queries, the
history span follows the dataset's fps, and nothing of LeRobot changes for anybody else."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy
from lerobot_p3po.policies.p3po.configuration_p3po import OBS_KEYPOINTS, P3POConfig

import lerobot_policy_p3po  # noqa: F401
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.training import TrainingFrames

from helpers import make_keypoint_dataset, run_ok


@pytest.fixture(scope="module")
def annotation():
    return Annotation(points=[[10.0, 10.0], [20, 20], [30, 30], [40, 40]], labels=list("abcd"),
                      image_size=[64, 64], image=np.zeros((64, 64, 3), np.uint8))


@pytest.fixture(scope="module")
def video_dataset(tmp_path_factory, annotation):
    root = tmp_path_factory.mktemp("kp_video") / "d"
    make_keypoint_dataset(root, annotation, episodes=3, length=12, camera=True)
    return root


@pytest.mark.parametrize("episodes", [None, [1, 2]])
def test_history_from_memory_equals_lerobots_queries(video_dataset, episodes):
    """The same values and the same padding as LeRobot's delta-timestamp queries, at every frame,
    also on an episode subset (absolute indices differ from row positions there)."""
    obs, act = [-6, -4, -2, 0], list(range(-6, 3))
    ds = LeRobotDataset("local/xarm_lift_kp", root=video_dataset, episodes=episodes,
                        delta_timestamps={OBS_KEYPOINTS: [i / 15 for i in obs], "action": [i / 15 for i in act]})
    frames = TrainingFrames.from_meta(ds.meta, [OBS_KEYPOINTS, "action"])
    for i in range(len(ds)):
        item = ds[i]
        index = item["index"][None]
        kp, kp_pad = frames.gather(OBS_KEYPOINTS, index, obs)
        a, a_pad = frames.gather("action", index, act)
        assert torch.equal(kp[0], item[OBS_KEYPOINTS]) and torch.equal(kp_pad[0], item[f"{OBS_KEYPOINTS}_is_pad"])
        assert torch.equal(a[0], item["action"]) and torch.equal(a_pad[0], item["action_is_pad"])


def test_history_span_follows_the_fps(video_dataset):
    meta = LeRobotDataset("local/xarm_lift_kp", root=video_dataset).meta
    cfg = P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1)
    assert cfg.history_stride is None and cfg.history_s == 3.0
    policy = make_policy(cfg, ds_meta=meta)  # 15 fps: 3 s over 9 gaps = 5 frames
    assert policy.config.history_stride == 5 and policy.config.observation_offsets == list(range(-45, 1, 5))
    for fps, stride in ((30, 10), (80, 27), (5, 2)):
        c = P3POConfig(device="cpu")
        c.resolve_history(fps)
        assert c.history_stride == stride
    given = P3POConfig(device="cpu", history_stride=3)
    given.resolve_history(30)
    assert given.history_stride == 3  # an explicit stride wins


def test_training_reads_no_video_of_its_own_dataset_only(video_dataset):
    """p3po's dataset stops decoding its camera; another instance of the same dataset (another
    policy's) still decodes it, and gives the same frames as before."""
    before = LeRobotDataset("local/xarm_lift_kp", root=video_dataset)
    image = before[5]["observation.image"]
    trained = LeRobotDataset("local/xarm_lift_kp", root=video_dataset)
    make_policy(P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1), ds_meta=trained.meta)
    assert "observation.image" not in trained[5] and trained.meta.video_keys == []
    other = LeRobotDataset("local/xarm_lift_kp", root=video_dataset)
    assert torch.equal(other[5]["observation.image"], image)
    assert "observation.image" in json.loads((video_dataset / "meta" / "info.json").read_text())["features"]


def test_importing_the_plugin_changes_nothing_else(tmp_path):
    """LeRobot's reader, the GL backend, torch threads and logging are as they were."""
    probe = (
        "import logging, os, sys, torch\n"
        "from lerobot.datasets import dataset_reader as r\n"
        "before = {n: getattr(r.DatasetReader, n) for n in dir(r.DatasetReader)}\n"
        "threads, levels = torch.get_num_threads(), {n: logging.getLogger(n).level for n in ('', 'lerobot')}\n"
        "import lerobot_policy_p3po\n"
        "after = {n: getattr(r.DatasetReader, n) for n in dir(r.DatasetReader)}\n"
        "assert before == after, set(after) ^ set(before)\n"
        "assert 'MUJOCO_GL' not in os.environ and 'mujoco' not in sys.modules\n"
        "assert torch.get_num_threads() == threads\n"
        "assert {n: logging.getLogger(n).level for n in ('', 'lerobot')} == levels\n"
        "print('untouched')\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "MUJOCO_GL"}
    assert "untouched" in run_ok([sys.executable, "-c", probe], timeout=120, env=env).stdout


def test_acts_data_path_is_untouched_by_p3po_training(video_dataset, tmp_path):
    """ACT's samples (delta timestamps, video) are identical whether or not p3po trained in the
    same process on the same dataset."""
    probe = (
        "import sys, torch\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        f"root = {str(video_dataset)!r}\n"
        "if sys.argv[1] == 'p3po':\n"
        "    import lerobot_policy_p3po\n"
        "    from lerobot.policies.factory import make_policy\n"
        "    from lerobot_p3po.policies.p3po.configuration_p3po import P3POConfig\n"
        "    mine = LeRobotDataset('local/xarm_lift_kp', root=root)\n"
        "    make_policy(P3POConfig(device='cpu', dim_model=32, n_heads=2, n_layers=1), ds_meta=mine.meta)\n"
        "steps = {'action': [i / 15 for i in range(5)]}\n"
        "act = LeRobotDataset('local/xarm_lift_kp', root=root, delta_timestamps=steps)\n"
        "torch.save([act[i] for i in (0, 7, 20)], sys.argv[2])\n"
    )
    for who in ("plain", "p3po"):
        run_ok([sys.executable, "-c", probe, who, tmp_path / f"{who}.pt"], timeout=120)
    plain, p3po = torch.load(tmp_path / "plain.pt"), torch.load(tmp_path / "p3po.pt")
    for a, b in zip(plain, p3po, strict=True):
        assert a.keys() == b.keys() and "observation.image" in a
        for k in a:
            assert (torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k]), k
