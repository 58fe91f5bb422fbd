"""Helpers shared by the test files: running the real command lines, and small real datasets."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.columns import INFO_ANNOTATION, INFO_PIPELINE, KEYPOINTS
from lerobot_p3po.pipeline import PipelineSettings

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
K, A = 4, 4
LANDMARKS = ["object_top_center", "object_top_corner_pp", "left_fingertip", "right_fingertip"]


def run(cmd: list[str], timeout: float = 300, env: dict | None = None, cwd: Path | None = None
        ) -> subprocess.CompletedProcess:
    """A command line of the product (or LeRobot's), offline, output captured."""
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env or ENV, timeout=timeout,
                          check=False, cwd=cwd)


def run_ok(cmd: list[str], timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    r = run(cmd, timeout, env)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def cli_in_process(capfd, argv: list) -> subprocess.CompletedProcess:
    """`lerobot-p3po ARGV` in this process: `lerobot_p3po.cli.main`, what the console script calls. For the
    bad-input paths, where a new process would spend its 6-20 s importing LeRobot before the one-line error;
    `capfd` captures at the file descriptors, so whatever a library prints counts too. The console script
    itself is run for real by test_record's `test_bad_flags_are_one_line`."""
    from lerobot_p3po import cli

    capfd.readouterr()
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as e:  # draccus' own exits, were one to escape
        code = e.code
    out, err = capfd.readouterr()
    return subprocess.CompletedProcess(argv, code, out, err)


def landmark_annotation() -> Annotation:
    from lerobot_p3po.sims.xarm import LANDMARK_NAMES, XarmLiftEnv

    env = XarmLiftEnv(observation_height=224, observation_width=224)
    try:
        obs, _ = env.reset(seed=0)
    finally:
        env.close()
    px = obs["landmarks_px"].reshape(-1, 2)[[LANDMARK_NAMES.index(n) for n in LANDMARKS]]
    return Annotation(
        points=px.tolist(), labels=LANDMARKS, image_size=[224, 224], landmarks=LANDMARKS, image=obs["pixels"]
    ).validate()


def make_keypoint_dataset(
    root: Path, annotation: Annotation, episodes: int = 3, length: int = 12, camera: bool = False
) -> LeRobotDataset:
    """A small keypoint dataset on disk; `camera`: with a 32x32 RGB video, as `propagate` keeps by default."""
    labels = annotation.labels
    info = {
        INFO_ANNOTATION: annotation.to_dict(with_image=True),
        INFO_PIPELINE: dataclasses.asdict(PipelineSettings()),
    }
    features = {
        KEYPOINTS: {
            "dtype": "float32",
            "shape": (K * 3,),
            "info": info,
            "names": [f"{lb}.{c}" for lb in labels for c in "xyz"],
        },
        "observation.keypoints_2d": {"dtype": "float32", "shape": (K * 2,), "names": None},
        "observation.keypoints_visible": {"dtype": "float32", "shape": (K,), "names": None},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["eef.x", "eef.y", "eef.z", "gripper"]},
        "action": {"dtype": "float32", "shape": (A,), "names": None},
    }
    if camera:
        features["observation.image"] = {"dtype": "video", "shape": (32, 32, 3),
                                          "names": ["height", "width", "channel"]}
    ds = LeRobotDataset.create("local/xarm_lift_kp", fps=15, features=features, root=root, use_videos=camera)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        start = rng.normal(0.5, 0.1, K * 3).astype(np.float32)
        for t in range(length):
            ds.add_frame(
                {
                    KEYPOINTS: start + 0.01 * t,
                    "observation.keypoints_2d": rng.uniform(0, 224, K * 2).astype(np.float32),
                    "observation.keypoints_visible": np.ones(K, np.float32),
                    "observation.state": rng.normal(size=4).astype(np.float32),
                    **({"observation.image": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)} if camera else {}),
                    "action": np.tanh(start[:A] + 0.1 * t).astype(np.float32),
                    "task": "Lift the object.",
                }
            )
        ds.save_episode()
    ds.finalize()
    return ds
