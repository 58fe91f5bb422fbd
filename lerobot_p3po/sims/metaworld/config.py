"""`--env.type=metaworld_rgbd`: LeRobot's MetaWorld env at a chosen resolution, plus metric depth,
calibration and ground-truth landmarks, so that P3-PO lifts its points to 3D (lerobot-eval,
lerobot-train, lerobot-p3po record). The stock `--env.type=metaworld` stays LeRobot's own."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE

from lerobot_p3po.errors import P3POError


def require_metaworld() -> None:
    try:
        import metaworld  # noqa: F401
    except ImportError:
        raise P3POError("MetaWorld is not installed: pip install 'lerobot-p3po[metaworld]' "
                        "(make test installs it)") from None


def check_task(task: str | None) -> str:
    """The MT50 task name as LeRobot writes it (`metaworld-pick-place-v3`), or a one-line error."""
    import lerobot.envs as envs_pkg

    tasks = json.loads((Path(envs_pkg.__file__).parent / "metaworld_config.json").read_text())["TASK_POLICY_MAPPING"]
    name = (task or "").removeprefix("metaworld-")
    if name not in tasks:
        near = [t for t in tasks if name.split("-")[0] and t.startswith(name.split("-")[0])][:4] or list(tasks)[:4]
        raise P3POError(f"unknown MetaWorld task '{task}': use an MT50 name such as "
                        f"{', '.join('metaworld-' + t for t in near)}")
    return f"metaworld-{name}"


@EnvConfig.register_subclass("metaworld_rgbd")
@dataclass
class MetaworldRGBDEnv(EnvConfig):
    """One MetaWorld task from LeRobot's camera (corner2, moved and flipped as LeRobot does) at
    observation_height x observation_width, with depth, intrinsics, extrinsics and landmarks."""

    task: str | None = "metaworld-pick-place-v3"
    fps: int = 80  # MetaWorld's control rate (LeRobot's metaworld fps)
    episode_length: int = 500  # LeRobot's MetaWorld episodes end after 500 steps
    obs_type: str = "pixels_agent_pos"
    observation_height: int = 224
    observation_width: int = 224
    render_depth: bool = True
    fresh_first_frame: bool = True  # render the reset frame after MetaWorld's kinematics are updated
    mujoco_gl: str = "egl"  # MuJoCo's OpenGL backend (egl | osmesa | glfw), unless MUJOCO_GL is set
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION, "agent_pos": OBS_STATE, "pixels": OBS_IMAGE, "depth": "observation.depth",
        }
    )

    def __post_init__(self):
        if self.obs_type != "pixels_agent_pos":
            raise P3POError(f"--env.obs_type={self.obs_type} is not supported: use pixels_agent_pos")
        if min(self.observation_height, self.observation_width) < 16:
            raise P3POError("--env.observation_height/width must be at least 16 pixels")
        # The task name is checked where the env is made (draccus would hide this error's message).
        h, w = self.observation_height, self.observation_width
        self.features["pixels"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(4,))

    @property
    def gym_kwargs(self) -> dict:
        return {"observation_width": self.observation_width, "observation_height": self.observation_height,
                "with_depth": self.render_depth, "max_episode_steps": self.episode_length,
                "fresh_first_frame": self.fresh_first_frame}

    def use_gl_backend(self) -> None:
        os.environ.setdefault("MUJOCO_GL", self.mujoco_gl)

    def make_env(self):
        """One env (no vector wrapper), for the recorder."""
        task = check_task(self.task)
        require_metaworld()
        self.use_gl_backend()
        from lerobot_p3po.sims.metaworld.env import MetaworldSim

        return MetaworldSim(task, **self.gym_kwargs)

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        import gymnasium as gym

        task = check_task(self.task)
        require_metaworld()
        self.use_gl_backend()
        from lerobot_p3po.sims.metaworld.env import MetaworldSim

        cls = gym.vector.AsyncVectorEnv if (use_async_envs and n_envs > 1) else gym.vector.SyncVectorEnv
        kwargs = self.gym_kwargs
        fns = [lambda: MetaworldSim(task, **kwargs) for _ in range(n_envs)]
        return {task: {0: cls(fns)}}  # LeRobot's layout: {suite: {task_id: VectorEnv}}
