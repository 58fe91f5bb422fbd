"""`--env.type=xarm`: the LeRobot EnvConfig of the XarmLift sim (lerobot-eval, lerobot-train)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE

from lerobot_p3po.cameras import camera_key
from lerobot_p3po.errors import P3POError

GYM_NAMESPACE = "lerobot_p3po"
TASKS = ("XarmLift-v0", "XarmPlace-v0")
# --env.cameras names -> the scene's cameras: `front` is gym-xarm's camera0 (every recording made before
# several cameras existed), `side` a fixed camera scene.py adds at the table's far end.
CAMERAS = {"front": "camera0", "side": "side_camera"}


@EnvConfig.register_subclass("xarm")
@dataclass
class XarmEnv(EnvConfig):
    """The xArm sim (gym-xarm's scene on current MuJoCo) with depth, calibration and variants: tasks
    XarmLift-v0 (lift the object) and XarmPlace-v0 (put it on a target disc)."""

    task: str | None = "XarmLift-v0"
    fps: int = 15
    episode_length: int | None = None  # None: 250 steps for XarmLift-v0, 400 for XarmPlace-v0
    obs_type: str = "pixels_agent_pos"
    render_mode: str = "rgb_array"
    observation_height: int = 224
    observation_width: int = 224
    render_depth: bool = True
    # The cameras that render (scene.CAMERAS: front = the scene's camera0, side = a fixed camera at the
    # table's far end). One: `observation.image` as always; several ('[front,side]'):
    # `observation.images.<name>` each, with its depth and calibration (lerobot_p3po.cameras).
    cameras: list[str] = field(default_factory=lambda: ["front"])
    # For image policies (ACT, Diffusion): the camera's depth as a second 3-channel image
    # (env.depth_image), `observation.images.depth` beside `observation.images.front`.
    depth_image: bool = False
    # The object (objects.py): a shape, or a list that each episode draws one from ('[cube,box]').
    object: str = "cube"  # cube | box | cylinder | prism | capsule
    cube_rgba: list[float] | None = None  # the object's [r, g, b, a] in [0, 1], any shape; None = teal
    cube_half_size: float | None = None  # the object's size scale (m, a cube's half edge); None = 0.035
    # Several instances of each shape: every episode also draws a size factor from this list
    # ('[0.8,1,1.2]': every size flag times 0.8, 1 or 1.2); None = 1 only.
    object_scales: list[float] | None = None
    box_half_sizes: list[float] | None = None  # box: [x, y, z] half sizes (m); y is across the fingers
    cylinder_radius: float | None = None  # cylinder (m); None = 0.8 x cube_half_size
    cylinder_half_height: float | None = None  # cylinder (m); None = cube_half_size
    object_yaw_range: float = 0.0  # the object's yaw is drawn in [-DEG, DEG] at reset (degrees)
    control_yaw: bool = False  # a 5-D action: [dx, dy, dz, gripper, wrist yaw rate]; 5-D agent_pos
    cube_xy_range: float = 0.05  # half-width (m) of the square the cube spawns in
    num_distractors: int = 0  # other-coloured cubes on the table, apart from the cube
    distractor_rgba: list[list[float]] | None = None  # one [r, g, b, a] per distractor
    lift_height: float = 0.05  # success: cube bottom this far (m) above the table
    target_rgba: list[float] | None = None  # XarmPlace-v0: the target disc's colour; None = terracotta
    target_radius: float = 0.06  # XarmPlace-v0: the target disc's radius (m)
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
        if self.episode_length is None:
            self.episode_length = 400 if self.task == "XarmPlace-v0" else 250
        h, w = self.observation_height, self.observation_width
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if not self.cameras or unknown or len(set(self.cameras)) != len(self.cameras):
            raise P3POError(f"--env.cameras={self.cameras}: name each camera once, from {', '.join(CAMERAS)}")
        if self.depth_image and len(self.cameras) > 1:
            raise P3POError("--env.depth_image=true gives one camera's depth as an image: use one --env.cameras")
        views = list(self.cameras) + (["depth"] if self.depth_image else [])
        if len(views) == 1:
            self.features["pixels"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
        else:  # LeRobot's multi-camera convention: pixels/<name> -> observation.images.<name>
            for c in views:
                self.features[f"pixels/{c}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
                self.features_map[f"pixels/{c}"] = camera_key(c, several=True)
        n = 5 if self.control_yaw else 4
        self.features[ACTION] = PolicyFeature(type=FeatureType.ACTION, shape=(n,))
        self.features["agent_pos"] = PolicyFeature(type=FeatureType.STATE, shape=(n,))

    @property
    def package_name(self) -> str:
        # Importing this module registers the gym id; LeRobot would otherwise import gym_xarm.
        return "lerobot_p3po.sims.xarm"

    def use_gl_backend(self) -> None:
        """MuJoCo picks its OpenGL backend when it is imported: choose it before the sim is built, as
        the process that renders (lerobot-eval, lerobot-p3po record). A MUJOCO_GL already set wins."""
        os.environ.setdefault("MUJOCO_GL", self.mujoco_gl)

    def check_task(self) -> None:
        if self.task not in TASKS:
            raise P3POError(f"unknown xArm task {self.task!r}: use --env.task={' or '.join(TASKS)}")

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        self.check_task()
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
            "cameras": list(self.cameras),
            "depth_image": self.depth_image,
            "cube_rgba": self.cube_rgba,
            "cube_half_size": self.cube_half_size,
            "object": self.object,
            "object_scales": self.object_scales,
            "box_half_sizes": self.box_half_sizes,
            "cylinder_radius": self.cylinder_radius,
            "cylinder_half_height": self.cylinder_half_height,
            "object_yaw_range": self.object_yaw_range,
            "control_yaw": self.control_yaw,
            "cube_xy_range": self.cube_xy_range,
            "num_distractors": self.num_distractors,
            "distractor_rgba": self.distractor_rgba,
            "lift_height": self.lift_height,
            "max_episode_steps": self.episode_length,
        } | ({"target_rgba": self.target_rgba, "target_radius": self.target_radius}
             if self.task == "XarmPlace-v0" else {})

    def env_kwargs(self) -> dict:
        """Keyword arguments of XarmLiftEnv itself (no gym wrappers)."""
        kw = dict(self.gym_kwargs)
        kw.pop("max_episode_steps")
        return kw
