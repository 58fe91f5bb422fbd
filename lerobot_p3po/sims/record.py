"""`lerobot-p3po record`: scripted-expert demonstrations of a sim as a LeRobotDataset v3.

    lerobot-p3po record --env.type=xarm --dataset.repo_id=local/xarm_lift --dataset.root=DIR \
        --num_episodes=30 --seed=0 [--env.cube_rgba='[0.6,0.2,0.7,1]' --env.num_distractors=2 ...]
    lerobot-p3po record --env.type=metaworld --env.task=metaworld-pick-place-v3 ...   (LeRobot's own env)
    lerobot-p3po record --env.type=metaworld_rgbd --env.task=... --env.observation_height=224 ...

Episode i is the expert's rollout from env seed `seed + j` (j counts attempts); an attempt the
expert fails is not recorded and is logged. `--num_workers=N` records in N processes at once
(worker w takes seeds seed + w, seed + w + N, ...; the same episodes as one process when the expert
never fails, worker 0's first, then worker 1's ...) and merges them with LeRobot's
`aggregate_datasets`. `observation.image`, `observation.state` and `action`
are what lerobot-eval feeds a policy from the same env and seed (for MetaWorld: LeRobot's wrapper,
camera and flips; MetaWorld's own scripted expert acts). Every frame also carries the sim's
ground-truth landmarks, and depth and calibration where the env renders them. With several xArm
cameras (`--env.cameras='[front,side]'`) each is recorded under LeRobot's multi-camera key
`observation.images.<name>`, with its depth, calibration and landmarks (lerobot_p3po.cameras). The dataset is
assembled under `<root>.partial` and renamed to `<root>` only when complete, so an interrupted run
never leaves a dataset that looks finished.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from lerobot.envs.configs import EnvConfig
from tqdm import tqdm

from lerobot_p3po.cameras import OBS_IMAGE, CameraKeys, keys_of
from lerobot_p3po.errors import P3POError, parse_flags
from lerobot_p3po.sims.metaworld.config import MetaworldRGBDEnv, check_task, require_metaworld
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
    env: EnvConfig = field(default_factory=XarmEnv)  # --env.type=xarm | metaworld | metaworld_rgbd and their flags
    dataset: DatasetRecordConfig = field(default_factory=DatasetRecordConfig)
    num_episodes: int = 30
    seed: int = 0  # env seed of the first attempt; later attempts use seed+1, seed+2, ...
    max_failures: int = 20  # give up after this many failed expert attempts (per worker)
    num_workers: int = 1  # recording processes (a core each; the video encoders share the rest)
    seed_stride: int = 1  # attempt j uses env seed seed + j * seed_stride (set per worker by num_workers)


@dataclass
class Sim:
    """What the recorder needs of a sim: the env, its expert and how to describe its frames."""

    env: object  # .height, .width, .task_description; .intrinsics / .world_from_camera with depth
    run_expert_episode: object  # (env, seed, max_steps, on_step) -> (success, steps)
    landmark_names: tuple[str, ...]
    has_depth: bool
    robot_type: str
    max_steps: int
    depth_max_m: float  # top of the depth encoder's range
    state_names: tuple[str, ...]
    action_names: tuple[str, ...] = ("dx", "dy", "dz", "gripper")
    landmark_index: list[int] | None = None  # the env's landmarks this task has (None: all)
    landmark_objects: tuple[str, ...] = ()  # the object each landmark lies on (annotate groups by it)
    # The recorded cameras: (LeRobot keys, the env's camera name or None for its only camera, K,
    # world_from_camera); K and the pose are None where the env knows no calibration.
    views: list[tuple[CameraKeys, str | None, np.ndarray | None, np.ndarray | None]] = field(default_factory=list)

    def __post_init__(self):
        if not self.views:  # one camera, the env's `intrinsics` / `world_from_camera` where it renders depth
            calib = (self.env.intrinsics, self.env.world_from_camera) if self.has_depth else (None, None)
            self.views = [(keys_of(OBS_IMAGE), None, *calib)]


def open_sim(env_cfg: EnvConfig) -> Sim:
    """The recorder's view of --env.type=xarm, metaworld (LeRobot's) or metaworld_rgbd."""
    from lerobot.envs.configs import MetaworldEnv

    if isinstance(env_cfg, XarmEnv):
        env_cfg.use_gl_backend()  # before MuJoCo is imported
        env_cfg.check_task()
        if env_cfg.depth_image:
            raise P3POError("--env.depth_image=true is a view for image policies, not recorded: record the depth "
                            "(observation.depth, the default) and convert it with xarm.env.depth_image")
        from lerobot_p3po.sims.xarm.env import XarmLiftEnv
        from lerobot_p3po.sims.xarm.expert import run_expert_episode
        from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

        env = (XarmPlaceEnv if env_cfg.task == "XarmPlace-v0" else XarmLiftEnv)(**env_cfg.env_kwargs())
        yaw = ("wrist_yaw",) if env.control_yaw else ()
        several = len(env.cameras) > 1
        views = [(env.obs_keys(c), c if several else None, k, env.camera_pose(i))
                 for c, i, k in zip(env.cameras, env._cam_ids, env.intrinsics_of, strict=True)]
        return Sim(env, run_expert_episode, env.landmark_names, env.render_depth, "xarm7", env_cfg.episode_length,
                   # the table at ~1 m, the floor up to the far clip; log quantisation keeps ~1 mm at the table
                   float(env.depth_far), ("eef.x", "eef.y", "eef.z", "gripper", *yaw),
                   ("dx", "dy", "dz", "gripper", *(("dyaw",) if yaw else ())), landmark_objects=env.landmark_objects,
                   views=views)
    if isinstance(env_cfg, MetaworldEnv | MetaworldRGBDEnv):
        require_metaworld()
        from lerobot_p3po.sims.metaworld.env import DEPTH_FAR_M, LANDMARK_NAMES, LANDMARK_OBJECTS, MetaworldSim
        from lerobot_p3po.sims.metaworld.expert import run_expert_episode

        if isinstance(env_cfg, MetaworldRGBDEnv):
            env = env_cfg.make_env()
        else:  # LeRobot's stock env, as lerobot-eval builds it (480 px, no depth)
            os.environ.setdefault("MUJOCO_GL", "egl")
            env = MetaworldSim(check_task(env_cfg.task))
        # Only the landmarks this task has become columns (object_2 exists on two-object tasks only).
        # The env is built as LeRobot builds it, without an extra reset: the first episode then starts
        # from the state lerobot-eval's first episode starts from.
        env._ensure_env()
        have = [i for i, p in enumerate(env.landmarks_world()) if np.isfinite(p).all()]
        return Sim(env, run_expert_episode, tuple(LANDMARK_NAMES[i] for i in have), env.with_depth, "sawyer",
                   env._max_episode_steps, DEPTH_FAR_M, ("hand.x", "hand.y", "hand.z", "gripper_distance"),
                   landmark_index=have, landmark_objects=tuple(LANDMARK_OBJECTS[i] for i in have))
    raise P3POError(f"no scripted expert for --env.type={env_cfg.type}: use xarm, metaworld or metaworld_rgbd")


def dataset_features(sim: Sim, use_videos: bool) -> dict:
    env, names = sim.env, sim.landmark_names
    h, w = env.height, env.width
    visual = "video" if use_videos else "image"
    feats, calib = {}, {}
    for keys, _, k, pose in sim.views:
        image = {"dtype": visual, "shape": (h, w, 3), "names": ["height", "width", "channels"]}
        cam = {}
        if k is not None:  # the envs that render depth also know their calibration
            cam = {
                "camera_intrinsics": np.asarray(k).round(6).tolist(),
                "camera_extrinsics": np.asarray(pose).round(6).tolist(),
                "camera_model": "pinhole",
                "camera_convention": "opencv (x right, y down, z forward); extrinsics are world_from_camera",
            }
            image["info"] = cam
        feats[keys.image], calib[keys.image] = image, cam
    # The order of the one-camera recordings: images, state, action, landmarks, depth.
    feats |= {
        "observation.state": {"dtype": "float32", "shape": (len(sim.state_names),), "names": list(sim.state_names)},
        "action": {"dtype": "float32", "shape": (len(sim.action_names),), "names": list(sim.action_names)},
    }
    for keys, *_ in sim.views:
        cam = calib[keys.image]
        feats[keys.landmarks_px] = {
            "dtype": "float32", "shape": (2 * len(names),), "names": [f"{n}.{c}" for n in names for c in ("u", "v")],
            "info": {"landmark_objects": list(sim.landmark_objects)},
        }
        feats[keys.landmarks_visible] = {"dtype": "float32", "shape": (len(names),), "names": list(names)}
        feats[keys.landmarks_3d] = {
            "dtype": "float32", "shape": (3 * len(names),), "names": [f"{n}.{c}" for n in names for c in "xyz"],
        }
        if sim.has_depth:
            feats[keys.depth] = {
                "dtype": visual, "shape": (h, w, 1), "names": ["height", "width", "channels"],
                "info": {"is_depth_map": True, **cam},
            }
    return feats


def _frame(obs: dict, action: np.ndarray, task: str, sim: Sim) -> dict:
    def pick(key: str, width: int) -> np.ndarray:
        a = np.asarray(obs[key], np.float32).reshape(-1, width)
        return (a if sim.landmark_index is None else a[sim.landmark_index]).ravel()

    frame = {"observation.state": np.asarray(obs["agent_pos"], np.float32), "action": action.astype(np.float32),
             "task": task}
    for keys, name, _, _ in sim.views:
        frame[keys.image] = obs["pixels"] if name is None else obs["pixels"][name]
        frame[keys.landmarks_px] = pick(keys.env(keys.landmarks_px), 2)
        frame[keys.landmarks_visible] = pick(keys.env(keys.landmarks_visible), 1)
        frame[keys.landmarks_3d] = pick(keys.env(keys.landmarks_3d), 3)
        if keys.env(keys.depth) in obs:
            frame[keys.depth] = obs[keys.env(keys.depth)]
    return frame


def _target(cfg: RecordConfig) -> Path:
    if cfg.num_episodes < 1:
        raise P3POError(f"--num_episodes={cfg.num_episodes}: record at least one episode")
    if cfg.num_workers < 1 or cfg.seed_stride < 1:
        raise P3POError("--num_workers and --seed_stride must be at least 1")
    root = Path(cfg.dataset.root or Path("outputs/datasets") / cfg.dataset.repo_id)
    if root.exists():
        if not cfg.dataset.overwrite:
            raise P3POError(f"{root} already exists: choose another --dataset.root or pass --dataset.overwrite=true")
        shutil.rmtree(root)
    return root


def _write_meta(root: Path, cfg: RecordConfig, seeds: list[int], failures: list[int], names: list[str]) -> None:
    env = asdict(cfg.env) | {"type": cfg.env.type}
    env.pop("features", None)
    env.pop("features_map", None)
    meta = {"env": env, "episode_seeds": seeds, "failed_seeds": failures, "landmark_names": names}
    (root / RECORD_META).write_text(json.dumps(meta, indent=2) + "\n")


def _remove_leftover(d: Path) -> None:
    if d.exists():
        log.warning("removing %s left by an interrupted run", d)
        shutil.rmtree(d)


def _worker(cfg: RecordConfig, index: int) -> None:
    """One recording process of --num_workers (spawned: a fresh interpreter, its own MuJoCo context)."""
    logging.basicConfig(level=logging.INFO, format=f"%(levelname)s [worker {index}] %(message)s")
    try:
        record(cfg, worker=index)
    except P3POError as e:
        raise SystemExit(f"error [worker {index}]: {e}") from None


def record_parallel(cfg: RecordConfig) -> Path:
    """--num_workers=N: N recorders on interleaved seed streams, merged into one dataset at root."""
    import multiprocessing

    from lerobot.datasets.aggregate import aggregate_datasets

    root = _target(cfg)
    n = min(cfg.num_workers, cfg.num_episodes)
    work = root.with_name(root.name + ".workers")  # the workers' datasets, removed once merged
    partial = root.with_name(root.name + ".partial")
    _remove_leftover(work)
    _remove_leftover(partial)
    roots = [work / f"worker{w}" for w in range(n)]
    ctx = multiprocessing.get_context("spawn")
    procs = []
    for w in range(n):
        sub = replace(cfg, num_workers=1, seed=cfg.seed + w * cfg.seed_stride, seed_stride=cfg.seed_stride * n,
                      num_episodes=cfg.num_episodes // n + (w < cfg.num_episodes % n),
                      dataset=replace(cfg.dataset, root=str(roots[w]), overwrite=False))
        procs.append(ctx.Process(target=_worker, args=(sub, w)))
        procs[-1].start()
    failed = []
    for w, proc in enumerate(procs):
        proc.join()
        if proc.exitcode != 0:
            failed.append(w)
    if failed:
        raise P3POError(f"recording worker(s) {failed} failed: see their messages above; nothing was written to {root}")
    aggregate_datasets([cfg.dataset.repo_id] * n, cfg.dataset.repo_id, roots=roots, aggr_root=partial)
    metas = [json.loads((r / RECORD_META).read_text()) for r in roots]
    seeds = [s for m in metas for s in m["episode_seeds"]]
    failures = [s for m in metas for s in m["failed_seeds"]]
    _write_meta(partial, cfg, seeds, failures, metas[0]["landmark_names"])
    partial.rename(root)
    shutil.rmtree(work)
    print(f"recorded {len(seeds)} episodes ({len(failures)} expert failures skipped) in {n} processes -> {root}")
    return root


def record(cfg: RecordConfig, worker: int | None = None) -> Path:
    """Records cfg.num_episodes expert episodes at the dataset root; `worker`: this process's index
    under --num_workers (labels its progress bar)."""
    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if cfg.num_workers > 1:
        return record_parallel(cfg)
    root = _target(cfg)
    sim = open_sim(cfg.env)
    env = sim.env
    partial = root.with_name(root.name + ".partial")
    _remove_leftover(partial)
    partial.parent.mkdir(parents=True, exist_ok=True)
    try:
        ds = LeRobotDataset.create(
            repo_id=cfg.dataset.repo_id,
            fps=cfg.env.fps,
            features=dataset_features(sim, cfg.dataset.use_videos),
            root=partial,
            robot_type=sim.robot_type,
            use_videos=cfg.dataset.use_videos,
            # Lossless HEVC decodes to the same depths at any preset: x265's "superfast" takes 6 xArm
            # episodes in 52 s instead of 63 (2 workers, 2 cores) at the same file size ("ultrafast":
            # 47 s, twice the size). RESULTS.md, thirty-seventh session.
            depth_encoder=DepthEncoderConfig(depth_min=0.1, depth_max=sim.depth_max_m, preset="superfast"),
            # Frames go to encoder threads while the sim renders the next ones (the second core), instead
            # of PNGs encoded at the episode's end. LeRobot drops a frame when its queue is full: a queue
            # that holds a whole episode never is.
            streaming_encoding=cfg.dataset.use_videos,
            encoder_queue_maxsize=sim.max_steps + 2,
        )
        seeds, failures, attempt = [], [], 0
        tag = "" if worker is None else f" (worker {worker})"
        bar = tqdm(total=cfg.num_episodes, desc=f"recording episodes{tag}", unit="ep", position=worker or 0)
        while len(seeds) < cfg.num_episodes:
            seed = cfg.seed + attempt * cfg.seed_stride
            attempt += 1
            ok, steps = sim.run_expert_episode(
                env, seed, sim.max_steps,
                on_step=lambda obs, act: ds.add_frame(_frame(obs, act, env.task_description, sim)),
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
    _write_meta(partial, cfg, seeds, failures, list(sim.landmark_names))
    partial.rename(root)
    print(f"recorded {len(seeds)} episodes ({len(failures)} expert failures skipped) -> {root}")
    return root


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    cfg = parse_flags(RecordConfig, argv)
    record(cfg)
    return 0
