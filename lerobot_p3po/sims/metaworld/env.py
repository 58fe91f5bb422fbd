"""LeRobot's MetaWorld env with what P3-PO needs beside the image: MetaWorld's raw observation (the
scripted expert's input), ground-truth landmarks, and optionally metric depth and calibration at a
chosen resolution (`--env.type=metaworld_rgbd`).

`MetaworldSim` subclasses LeRobot's own `lerobot.envs.metaworld.MetaworldEnv`: the env is built,
seeded, stepped, flipped and reset by LeRobot's code, so at LeRobot's resolution (480) its `pixels`
and `agent_pos` are exactly what `lerobot-eval --env.type=metaworld` feeds a policy
(tests/test_metaworld.py compares them). It only adds keys:

  depth              (H, W, 1) float32 metric z-depth (m), clipped at DEPTH_FAR_M   (with_depth)
  camera_intrinsics  (9,) float32      K of the flipped image, OpenCV pixel convention  (with_depth)
  camera_extrinsics  (16,) float32     world_from_camera of the flipped image, OpenCV axes  (with_depth)
  landmarks_px / landmarks_visible / landmarks_3d   as in the xArm sim (camera frame, OpenCV axes)

Landmarks (LANDMARK_NAMES, the same names on every MT50 task) come from what every MetaWorld env
already knows, nothing is placed by hand:
  hand      the gripper's tool centre (`tcp_center`, between the pads)
  left_pad, right_pad   the finger pads' bodies (`leftpad`, `rightpad`)
  object    the task's first object (`_get_pos_objects()[:3]`: puck, drawer handle, button, peg...)
  object_2  its second object where it has one (`_get_pos_objects()[3:6]`, e.g. the stick-pull
            thermos, the hammer's nail); NaN and never visible on one-object tasks
  goal      the task's target as drawn (its `goal` site where it has one, else `_target_pos`): a
            point in space on some tasks (pick-place)

LeRobot's reset frame shows bodies and sites that MetaWorld places through the model (drawers,
pegs, goal markers) where the previous episode left them: the kinematics are recomputed at the
first step. The stock env keeps that (its frames are LeRobot's); `fresh_first_frame` (the depth
variant's default) recomputes them before the reset frame is rendered.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from lerobot.envs.metaworld import MetaworldEnv

from lerobot_p3po import geometry

LANDMARK_NAMES = ("hand", "left_pad", "right_pad", "object", "object_2", "goal")
# What moves together (annotate groups the points by it): each finger closes on its own, so each pad
# is its own object (tracked as one gripper, the closing fingers drift 6-8 px at 224 px).
LANDMARK_OBJECTS = ("hand", "left_finger", "right_finger", "object", "object_2", "goal")
# Visible = no rendered surface more than this in front of the landmark at its pixel (3x3 window).
# MetaWorld's object landmarks are centres (a puck's, a handle's), up to ~3 cm behind the surface the
# camera sees; every occluder that matters (arm, gripper, drawer, door) is nearer than that.
VISIBILITY_TOLERANCE_M = 0.03
DEPTH_FAR_M = 3.0  # the scene lies within ~2 m of the camera; the far clip is the wall behind it
LEROBOT_SIZE = 480  # LeRobot's wrapper renders at MetaWorld's default size


class MetaworldSim(MetaworldEnv):
    """LeRobot's MetaWorld env (`task` as LeRobot names it, e.g. `metaworld-pick-place-v3`) plus the
    raw observation (`raw_obs`), landmarks and, with `with_depth`, depth and calibration."""

    def __init__(self, task: str, observation_width: int = LEROBOT_SIZE, observation_height: int = LEROBOT_SIZE,
                 with_depth: bool = False, max_episode_steps: int | None = None, fresh_first_frame: bool = False):
        super().__init__(task=task, obs_type="pixels_agent_pos", observation_width=observation_width,
                         observation_height=observation_height)
        self.with_depth = with_depth
        self.fresh_first_frame = fresh_first_frame
        self._resetting = False
        if max_episode_steps is not None:
            self._max_episode_steps = max_episode_steps
        self.raw_obs: np.ndarray | None = None
        h, w, n = observation_height, observation_width, len(LANDMARK_NAMES)
        box = gym.spaces.Box
        spaces = dict(self.observation_space.spaces)
        spaces |= {
            "landmarks_px": box(-1e6, 1e6, (2 * n,), np.float32),
            "landmarks_visible": box(0.0, 1.0, (n,), np.float32),
            "landmarks_3d": box(-1e6, 1e6, (3 * n,), np.float32),
        }
        if with_depth:
            spaces |= {
                "depth": box(0.0, DEPTH_FAR_M, (h, w, 1), np.float32),
                "camera_intrinsics": box(-1e6, 1e6, (9,), np.float32),
                "camera_extrinsics": box(-1e6, 1e6, (16,), np.float32),
            }
        self.observation_space = gym.spaces.Dict(spaces)
        self.intrinsics: np.ndarray | None = None
        self.world_from_camera: np.ndarray | None = None

    @property
    def height(self) -> int:
        return self.observation_height

    @property
    def width(self) -> int:
        return self.observation_width

    def _ensure_env(self) -> None:
        if self._env is not None:
            return
        super()._ensure_env()  # LeRobot's construction: task, camera placement, seeded resets
        env = self._env
        if (self.height, self.width) != (LEROBOT_SIZE, LEROBOT_SIZE):
            # LeRobot's wrapper renders at 480 whatever its observation size says: a renderer of
            # our size on the same camera.
            from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

            old = env.mujoco_renderer
            env.mujoco_renderer = MujocoRenderer(env.model, env.data, width=self.width, height=self.height,
                                                 camera_id=old.camera_id)
            old.close()
        m = env.model
        cam = m.camera(self.camera_name).id
        self._cam = cam
        self.intrinsics = geometry.intrinsics_from_fovy(float(m.cam_fovy[cam]), self.height, self.width)
        extent = float(m.stat.extent)
        self._near, self._far = m.vis.map.znear * extent, m.vis.map.zfar * extent
        self.world_from_camera = self._world_from_camera()  # a fixed camera (LeRobot's reset placed it)

    # ---- geometry --------------------------------------------------------------------------------
    def _world_from_camera(self) -> np.ndarray:
        """Pose of the camera of the image as the env hands it out: MuJoCo's camera looks down -z with
        y up (OpenCV: diag(1, -1, -1)), and LeRobot flips the image on both axes (a half turn about the
        optical axis: diag(-1, -1, 1)); together diag(-1, 1, -1)."""
        d = self._env.data
        t = np.eye(4)
        t[:3, :3] = d.cam_xmat[self._cam].reshape(3, 3) @ np.diag([-1.0, 1.0, -1.0])
        t[:3, 3] = d.cam_xpos[self._cam]
        return t

    def landmarks_world(self) -> np.ndarray:
        """(L, 3) world positions of LANDMARK_NAMES (NaN where the task has no such thing)."""
        e = self._env
        objects = np.asarray(e._get_pos_objects(), np.float64).ravel()
        second = objects[3:6] if objects.size >= 6 else np.full(3, np.nan)
        # The goal as the scene draws it (its `goal` site, which follows _target_pos from the first step
        # on), else the target itself.
        sites = {e.model.site(i).name for i in range(e.model.nsite)}
        if "goal" in sites:
            goal = e.data.site("goal").xpos.astype(np.float64)
        else:
            goal = np.full(3, np.nan) if e._target_pos is None else np.asarray(e._target_pos, np.float64)
        return np.stack([
            np.asarray(e.tcp_center, np.float64),
            e.data.body("leftpad").xpos, e.data.body("rightpad").xpos,
            objects[:3], second, goal,
        ])

    def _linear_depth(self, zbuffer: np.ndarray) -> np.ndarray:
        """OpenGL's [0, 1] depth buffer -> metric z-depth (MuJoCo's near/far planes scale with the extent)."""
        n, f = self._near, self._far
        z = n / (1.0 - zbuffer.astype(np.float64) * (1.0 - n / f))
        return np.minimum(z, DEPTH_FAR_M).astype(np.float32)

    # ---- observations ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, **kwargs):
        self._resetting = True
        try:
            return super().reset(seed=seed, **kwargs)
        finally:
            self._resetting = False

    def _format_raw_obs(self, raw_obs: np.ndarray) -> dict:
        self.raw_obs = raw_obs
        if self._resetting and self.fresh_first_frame:
            # MetaWorld places some bodies and sites through the model (drawer, peg, goal marker) and
            # renders the reset frame before the kinematics are recomputed: LeRobot's first frame
            # shows them where the previous episode had them (up to 13 px off at 224 px). Forward
            # kinematics only (no time step): the episode's dynamics are unchanged.
            import mujoco

            mujoco.mj_forward(self._env.model, self._env.data)
        # One render gives colour and depth; flipped on both axes as LeRobot flips corner2's image.
        rgb, zbuf = self._env.mujoco_renderer.render("rgbd_tuple")
        rgb, depth = np.flip(rgb, (0, 1)).copy(), self._linear_depth(np.flip(zbuf, (0, 1)))
        t = self._world_from_camera()
        cam_pts = geometry.world_to_camera(self.landmarks_world(), t)
        px = geometry.project(cam_pts, self.intrinsics)
        px[~np.isfinite(cam_pts).all(axis=1)] = np.nan
        obs = {
            "pixels": rgb,
            "agent_pos": raw_obs[:4],
            "landmarks_px": px.astype(np.float32).ravel(),
            "landmarks_visible": geometry.landmark_visibility(depth, cam_pts, px, VISIBILITY_TOLERANCE_M),
            "landmarks_3d": cam_pts.astype(np.float32).ravel(),
        }
        if self.with_depth:
            obs |= {
                "depth": depth[..., None],
                "camera_intrinsics": self.intrinsics.astype(np.float32).ravel(),
                "camera_extrinsics": t.astype(np.float32).ravel(),
            }
        self.world_from_camera = t
        return obs
