"""`--env.type=xarm`: the LeRobot EnvConfig of the XarmLift sim (lerobot-eval, lerobot-train)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE

from lerobot_p3po.errors import P3POError

GYM_NAMESPACE = "lerobot_p3po"


@EnvConfig.register_subclass("xarm")
@dataclass
class XarmEnv(EnvConfig):
    """The xArm lift sim (gym-xarm's scene on current MuJoCo) with depth, calibration and variants."""

    task: str | None = "XarmLift-v0"
    fps: int = 15
    episode_length: int = 250
    obs_type: str = "pixels_agent_pos"
    render_mode: str = "rgb_array"
    observation_height: int = 224
    observation_width: int = 224
    render_depth: bool = True
    cube_rgba: list[float] | None = None  # [r, g, b, a] in [0, 1]; None = the scene's teal
    cube_half_size: float | None = None  # metres; None = the scene's 0.035
    cube_xy_range: float = 0.05  # half-width (m) of the square the cube spawns in
    num_distractors: int = 0  # other-coloured cubes on the table, apart from the cube
    distractor_rgba: list[list[float]] | None = None  # one [r, g, b, a] per distractor
    lift_height: float = 0.05  # success: cube bottom this far (m) above the table
    mujoco_gl: str = "egl"  # MuJoCo's OpenGL backend (egl | osmesa | glfw), unless MUJOCO_GL is set
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,))}
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "pixels": OBS_IMAGE,
            "depth": "observation.depth",
        }
    )

    def __post_init__(self):
        if self.obs_type != "pixels_agent_pos":
            raise P3POError(f"--env.obs_type={self.obs_type} is not supported: use pixels_agent_pos")
        h, w = self.observation_height, self.observation_width
        self.features["pixels"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(4,))

    @property
    def package_name(self) -> str:
        # Importing this module registers the gym id; LeRobot would otherwise import gym_xarm.
        return "lerobot_p3po.sims.xarm"

    def use_gl_backend(self) -> None:
        """MuJoCo picks its OpenGL backend when it is imported: choose it before the sim is built, as
        the process that renders (lerobot-eval, lerobot-p3po record). A MUJOCO_GL already set wins."""
        os.environ.setdefault("MUJOCO_GL", self.mujoco_gl)

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        self.use_gl_backend()
        return super().create_envs(n_envs, use_async_envs)

    @property
    def gym_id(self) -> str:
        return f"{GYM_NAMESPACE}/{self.task}"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "observation_height": self.observation_height,
            "observation_width": self.observation_width,
            "render_depth": self.render_depth,
            "cube_rgba": self.cube_rgba,
            "cube_half_size": self.cube_half_size,
            "cube_xy_range": self.cube_xy_range,
            "num_distractors": self.num_distractors,
            "distractor_rgba": self.distractor_rgba,
            "lift_height": self.lift_height,
            "max_episode_steps": self.episode_length,
        }

    def env_kwargs(self) -> dict:
        """Keyword arguments of XarmLiftEnv itself (no gym wrappers)."""
        kw = dict(self.gym_kwargs)
        kw.pop("max_episode_steps")
        return kw
