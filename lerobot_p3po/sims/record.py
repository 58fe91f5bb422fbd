"""`lerobot-p3po record`: scripted-expert demonstrations of the xArm sim as a LeRobotDataset v3.

    lerobot-p3po record --env.type=xarm --dataset.repo_id=local/xarm_lift --dataset.root=DIR \
        --num_episodes=30 --seed=0 [--env.cube_rgba='[0.6,0.2,0.7,1]' --env.num_distractors=2 ...]

Episode i is the expert's rollout from env seed `seed + j` (j counts attempts); an attempt the
expert fails is not recorded and is logged. The dataset is assembled under `<root>.partial` and
renamed to `<root>` only when complete, so an interrupted run never leaves a dataset that looks
finished.
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from lerobot.envs.configs import EnvConfig
from tqdm import tqdm

from lerobot_p3po.dataset.columns import LANDMARKS_3D, LANDMARKS_PX, LANDMARKS_VISIBLE
from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.sims.xarm import XarmEnv

log = logging.getLogger("lerobot_p3po.sims.record")
RECORD_META = "meta/p3po_record.json"  # env settings and the seed of every recorded episode


@dataclass
class DatasetRecordConfig:
    repo_id: str = "local/xarm_lift"
    root: str | None = None  # default: outputs/datasets/<repo_id>
    overwrite: bool = False  # replace an existing dataset at root
    use_videos: bool = True  # RGB and depth as video (depth: lossless 12-bit HEVC); else images


@dataclass
class RecordConfig:
    env: EnvConfig = field(default_factory=XarmEnv)  # --env.type=xarm and its variant flags
    dataset: DatasetRecordConfig = field(default_factory=DatasetRecordConfig)
    num_episodes: int = 30
    seed: int = 0  # env seed of the first attempt; later attempts use seed+1, seed+2, ...
    max_failures: int = 20  # give up after this many failed expert attempts


def dataset_features(env, use_videos: bool) -> dict:
    from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES

    h, w = env.height, env.width
    cam = {
        "camera_intrinsics": env.intrinsics.round(6).tolist(),
        "camera_extrinsics": env.world_from_camera.round(6).tolist(),
        "camera_model": "pinhole",
        "camera_convention": "opencv (x right, y down, z forward); extrinsics are world_from_camera",
    }
    visual = "video" if use_videos else "image"
    feats = {
        "observation.image": {"dtype": visual, "shape": (h, w, 3), "names": ["height", "width", "channels"],
                              "info": cam},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["eef.x", "eef.y", "eef.z", "gripper"]},
        "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "gripper"]},
        LANDMARKS_PX: {
            "dtype": "float32",
            "shape": (2 * len(LANDMARK_NAMES),),
            "names": [f"{n}.{c}" for n in LANDMARK_NAMES for c in ("u", "v")],
        },
        LANDMARKS_VISIBLE: {
            "dtype": "float32", "shape": (len(LANDMARK_NAMES),), "names": list(LANDMARK_NAMES),
        },
        LANDMARKS_3D: {
            "dtype": "float32",
            "shape": (3 * len(LANDMARK_NAMES),),
            "names": [f"{n}.{c}" for n in LANDMARK_NAMES for c in ("x", "y", "z")],
        },
    }
    if env.render_depth:
        feats["observation.depth"] = {
            "dtype": visual, "shape": (h, w, 1), "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, **cam},
        }
    return feats


def _frame(obs: dict, action: np.ndarray, task: str) -> dict:
    frame = {
        "observation.image": obs["pixels"],
        "observation.state": obs["agent_pos"].astype(np.float32),
        "action": action.astype(np.float32),
        LANDMARKS_PX: obs["landmarks_px"].astype(np.float32),
        LANDMARKS_VISIBLE: obs["landmarks_visible"].astype(np.float32),
        LANDMARKS_3D: obs["landmarks_3d"].astype(np.float32),
        "task": task,
    }
    if "depth" in obs:
        frame["observation.depth"] = obs["depth"]
    return frame


def record(cfg: RecordConfig) -> Path:
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if not isinstance(cfg.env, XarmEnv):
        raise P3POError(f"the scripted expert exists for --env.type=xarm only, not {cfg.env.type}")
    if cfg.num_episodes < 1:
        raise P3POError(f"--num_episodes={cfg.num_episodes}: record at least one episode")
    root = Path(cfg.dataset.root or Path("outputs/datasets") / cfg.dataset.repo_id)
    if root.exists():
        if not cfg.dataset.overwrite:
            raise P3POError(f"{root} already exists: choose another --dataset.root or pass --dataset.overwrite=true")
        shutil.rmtree(root)
    partial = root.with_name(root.name + ".partial")
    if partial.exists():
        log.warning("removing %s left by an interrupted run", partial)
        shutil.rmtree(partial)
    partial.parent.mkdir(parents=True, exist_ok=True)

    cfg.env.use_gl_backend()  # before MuJoCo is imported
    from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES, XarmLiftEnv
    from lerobot_p3po.sims.xarm.expert import run_expert_episode

    env = XarmLiftEnv(**cfg.env.env_kwargs())
    try:
        ds = LeRobotDataset.create(
            repo_id=cfg.dataset.repo_id,
            fps=cfg.env.fps,
            features=dataset_features(env, cfg.dataset.use_videos),
            root=partial,
            robot_type="xarm7",
            use_videos=cfg.dataset.use_videos,
            # Depth range of this scene (table ~1 m, floor up to the far clip); log quantisation
            # keeps ~1 mm resolution at the table.
            depth_encoder=DepthEncoderConfig(depth_min=0.1, depth_max=float(env.depth_far)),
        )
        seeds, failures, attempt = [], [], 0
        bar = tqdm(total=cfg.num_episodes, desc="recording episodes", unit="ep")
        while len(seeds) < cfg.num_episodes:
            seed = cfg.seed + attempt
            attempt += 1
            ok, steps = run_expert_episode(
                env, seed, cfg.env.episode_length,
                on_step=lambda obs, act: ds.add_frame(_frame(obs, act, env.task_description)),
            )
            if ok:
                ds.save_episode()
                seeds.append(seed)
                bar.update(1)
            else:
                ds.clear_episode_buffer()
                failures.append(seed)
                log.warning("expert failed on seed %d after %d steps: episode not recorded", seed, steps)
                if len(failures) > cfg.max_failures:
                    raise P3POError(
                        f"the expert failed {len(failures)} times ({failures}): check the env variant flags"
                    )
        bar.close()
        ds.finalize()
    finally:
        env.close()
    meta = {"env": asdict(cfg.env) | {"type": "xarm"}, "episode_seeds": seeds, "failed_seeds": failures,
            "landmark_names": list(LANDMARK_NAMES)}
    meta["env"].pop("features", None)
    meta["env"].pop("features_map", None)
    (partial / RECORD_META).write_text(json.dumps(meta, indent=2) + "\n")
    partial.rename(root)
    print(f"recorded {len(seeds)} episodes ({len(failures)} expert failures skipped) -> {root}")
    return root


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = parse_flags(RecordConfig, argv)
    record(cfg)
    return 0
