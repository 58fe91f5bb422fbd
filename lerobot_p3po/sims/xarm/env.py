"""XarmLift: gym-xarm's lift task as a Gymnasium env on current MuJoCo, with depth, camera
calibration, object shapes (objects.py), yaw, distractors and ground-truth landmarks.

Task: lift the object. Success (`info["is_success"]`, which also terminates the episode): the
object's bottom is at least `lift_height` (default 5 cm) above the table top.

Observations (dict):
  pixels             (H, W, 3) uint8   RGB from `camera0`
  agent_pos          (4,) float32      gripper centre xyz in the world frame (m) + finger joint (rad)
                     (5,) with control_yaw: + the wrist's yaw (rad, 0 = fingers closing along y)
  depth              (H, W, 1) float32 metric z-depth (m) from `camera0`, clipped at `depth_far`
                                       (only when render_depth=True)
  camera_intrinsics  (9,) float32      K, row-major, OpenCV pixel convention
  camera_extrinsics  (16,) float32     world_from_camera 4x4, row-major, OpenCV camera axes
  landmarks_px       (2L,) float32     ground-truth landmark pixels [u0, v0, u1, v1, ...]
  landmarks_visible  (L,) float32      1 where the landmark is not occluded (see `landmark_visibility`)
  landmarks_3d       (3L,) float32     ground-truth landmark positions in the camera frame (m, OpenCV
                                       axes), visible or not: the keypoint oracle's input

For image policies (LeRobot's ACT, Diffusion: a camera is a 3-channel image through their
backbone), `depth_image=True` gives the depth as a second camera: `pixels` is then the dict
{"front": RGB, "depth": depth_image(depth)} (`observation.images.front`, `observation.images.depth`).

Several cameras (`cameras=["front", "side"]`): `pixels` is a dict {name: RGB} (LeRobot makes it
`observation.images.<name>`), and each camera's depth, calibration and landmarks come under
`images.<name>_depth`, `camera_intrinsics.<name>`, `camera_extrinsics.<name>`, `landmarks_px.<name>`,
`landmarks_visible.<name>`, `landmarks_3d.<name>` (lerobot_p3po.cameras). With one camera (the
default, `front`: the scene's camera0) the keys are the ones above.

Actions: Box(-1, 1, (4,)): xyz moves of the gripper (1/20 of the action is added to the mocap
target each step, as in gym-xarm) and the gripper command (+1 closes, -1 opens). With
control_yaw, (5,): a fifth entry turns the wrist about the vertical, YAW_STEP_RAD per step at 1.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.cameras import camera_key, keys_of
from lerobot_p3po.errors import P3POError
from lerobot_p3po.sims.xarm.objects import ObjectShape, grasp_yaw, make_shapes, parse_objects, parse_scales, yaw_quat
from lerobot_p3po.sims.xarm.config import CAMERAS
from lerobot_p3po.sims.xarm.render import RgbdRenderer
from lerobot_p3po.sims.xarm.scene import (
    CUBE_DEFAULT_XY,
    GRIPPER_DEFAULT_POS,
    TABLE_TOP_Z,
    SceneError,
    SceneOptions,
    build_model,
)

# The depth-as-image range: the xArm scene's table, cube and arm lie 0.55-1.4 m from camera0 (the
# background 4 m): 1.5 m is white, ~4 mm per grey level.
DEPTH_IMAGE_RANGE_M = (0.5, 1.5)


def depth_image(depth: np.ndarray, near: float = DEPTH_IMAGE_RANGE_M[0], far: float = DEPTH_IMAGE_RANGE_M[1]
                ) -> np.ndarray:
    """(H, W[, 1]) metric depth -> (H, W, 3) uint8, linear over [near, far], the grey repeated in each
    channel: the depth as the RGB image an image policy's backbone takes."""
    d = np.asarray(depth, np.float32).reshape(*np.shape(depth)[:2])
    g = np.round(np.clip((d - near) / (far - near), 0.0, 1.0) * 255.0).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=-1)


# The fixed, ordered list of ground-truth landmarks. The object's (objects.py: the same names on
# every shape) are named by the signs of their (x, y) in the object's own frame. A fingertip is a
# point ON its finger's surface near the tip (the scene's own `ee` sites lie inside the finger
# meshes, so the depth test would call them hidden by their own finger on most frames): see
# _finger_surface_points.
LANDMARK_NAMES = (
    "object_top_center",
    "object_top_corner_pp",
    "object_top_corner_pm",
    "object_top_corner_mm",
    "object_top_corner_mp",
    "left_fingertip",
    "right_fingertip",
    "gripper_center",
)
LANDMARK_OBJECTS = ("object",) * 5 + ("gripper",) * 3  # the object each landmark lies on
# A landmark is visible when no surface lies more than this in front of it, in a 3x3 pixel
# neighbourhood of its projection. 1 cm: a landmark on a face of the cube is within ~4 mm (one
# pixel footprint at ~1 m, times the slope of the face) of the rendered surface, while every
# occluder in this scene (fingers, arm, other cubes) is thicker than 1 cm.
VISIBILITY_TOLERANCE_M = 0.01
FINGERTIP_RADIUS_M = 0.015  # a fingertip landmark lies on the finger's surface within this of its tip
GRIPPER_OPEN, GRIPPER_CLOSE = -1.0, 1.0
YAW_STEP_RAD = 0.5  # the mocap leads the wrist by this at a yaw action of 1; the weld follows ~1/10 of
# the lead per step (as it does the xyz moves): ~3 degrees a step, 90 degrees in ~1.5 s
_SETTLE_SUBSTEPS = 200  # arm and cube come to rest on reset (0.4 s of sim)


class XarmLiftEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}
    landmark_names = LANDMARK_NAMES
    landmark_objects = LANDMARK_OBJECTS
    task = "XarmLift-v0"
    task_description = "Lift the object."

    def __init__(
        self,
        observation_height: int = 224,
        observation_width: int = 224,
        render_depth: bool = True,
        cube_rgba: tuple[float, ...] | list[float] | None = None,
        cube_half_size: float | None = None,
        object: str | list[str] = "cube",
        object_scales: list[float] | None = None,
        box_half_sizes: list[float] | None = None,
        cylinder_radius: float | None = None,
        cylinder_half_height: float | None = None,
        object_yaw_range: float = 0.0,
        control_yaw: bool = False,
        cube_xy_range: float = 0.05,
        gripper_xyz_range: float = 0.05,
        num_distractors: int = 0,
        distractor_rgba: list[list[float]] | None = None,
        lift_height: float = 0.05,
        depth_far: float = 4.0,
        render_mode: str = "rgb_array",
        cameras: list[str] | tuple[str, ...] = ("front",),
        scene: dict | None = None,
        depth_image: bool = False,
    ):
        # Unset variants keep SceneOptions' defaults (the scene's own cube).
        variants = {"image_height": observation_height, "image_width": observation_width,
                    "num_distractors": num_distractors, **(scene or {})}
        if cube_rgba is not None:
            variants["cube_rgba"] = tuple(float(c) for c in cube_rgba)
        if distractor_rgba:
            variants["distractor_rgba"] = tuple(tuple(float(x) for x in c) for c in distractor_rgba)
        half = 0.035 if cube_half_size is None else float(cube_half_size)
        self.shapes = make_shapes(parse_objects(object), parse_scales(object_scales), half, box_half_sizes,
                                  cylinder_radius, cylinder_half_height)
        if not 0.0 <= cube_xy_range <= 0.15:
            raise SceneError(f"cube_xy_range={cube_xy_range} m leaves the table's reach: use 0-0.15")
        if not 0.0 <= object_yaw_range <= 180.0:
            raise SceneError(f"object_yaw_range={object_yaw_range} degrees: use 0-180")
        # One compiled scene per shape and size (each holds exactly one object), built when first drawn.
        self._base_opts = SceneOptions(**variants, shape=self.shapes[0])
        self._scenes: dict[tuple, tuple] = {}
        self._tips: dict[tuple, tuple] = {}
        self.object_yaw_range = float(object_yaw_range)
        self.control_yaw = bool(control_yaw)
        self.render_mode = render_mode
        self.render_depth = render_depth
        self.cube_xy_range = float(cube_xy_range)
        self.gripper_xyz_range = float(gripper_xyz_range)
        self.lift_height = float(lift_height)
        self.depth_far = float(depth_far)
        self.height, self.width = observation_height, observation_width
        self.cameras = tuple(cameras)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if not self.cameras or unknown or len(set(self.cameras)) != len(self.cameras):
            raise SceneError(f"cameras={list(self.cameras)}: name each camera once, from {', '.join(CAMERAS)}")
        if depth_image and len(self.cameras) > 1:
            raise SceneError("depth_image=True gives one camera's depth as an image: use one camera")
        self.depth_image = bool(depth_image)
        self._renderer: RgbdRenderer | None = None
        self.gripper_rotation = np.array([0.0, 1.0, 0.0, 0.0])  # fingers down (wrist yaw 0)
        self._rest_rotation = np.diag([1.0, -1.0, -1.0])  # that quaternion as a matrix
        self._use_scene(self.shapes[0])
        self._symmetry_turn = 0.0
        self.intrinsics_of = [geometry.intrinsics_from_fovy(float(self.model.cam_fovy[i]), self.height, self.width)
                              for i in self._cam_ids]
        self.intrinsics = self.intrinsics_of[0]

        h, w, n_lm = self.height, self.width, len(self.landmark_names)
        n_act = 5 if self.control_yaw else 4
        box = gym.spaces.Box
        rgb = box(0, 255, (h, w, 3), np.uint8)
        views = {c: rgb for c in self.cameras} | ({"depth": rgb} if self.depth_image else {})
        spaces = {"pixels": gym.spaces.Dict(views) if len(views) > 1 else rgb,
                  "agent_pos": box(-10.0, 10.0, (n_act,), np.float32)}
        for c in self.cameras:
            keys = self.obs_keys(c)
            spaces |= {
                keys.env(keys.intrinsics): box(-1e6, 1e6, (9,), np.float32),
                keys.env(keys.extrinsics): box(-1e6, 1e6, (16,), np.float32),
                keys.env(keys.landmarks_px): box(-1e6, 1e6, (2 * n_lm,), np.float32),
                keys.env(keys.landmarks_visible): box(0.0, 1.0, (n_lm,), np.float32),
                keys.env(keys.landmarks_3d): box(-1e6, 1e6, (3 * n_lm,), np.float32),
            }
            if render_depth:
                spaces[keys.env(keys.depth)] = box(0.0, self.depth_far, (h, w, 1), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = box(-1.0, 1.0, (n_act,), np.float32)

    def _use_scene(self, shape: ObjectShape) -> None:
        """Switches to the compiled scene holding `shape` (compiled, and its ids read, once)."""
        opts = dataclasses.replace(self._base_opts, shape=shape)
        if shape.key not in self._scenes:
            model = build_model(opts)
            # The mocap weld must hold link7 exactly at the mocap pose (zero relative pose), as
            # gym-xarm's mocap.reset does; the compiled default keeps the MJCF's initial offset.
            for i in np.flatnonzero(model.eq_type == mujoco.mjtEq.mjEQ_WELD):
                model.eq_data[i, 3:6] = 0.0
                model.eq_data[i, 6:10] = [1.0, 0.0, 0.0, 0.0]
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)  # camera pose etc. are valid before the first reset
            self._scenes[shape.key] = (model, data, None)
        if hasattr(self, "shape"):  # keep the current scene's renderer with it
            self._scenes[self.shape.key] = (self.model, self.data, self._renderer)
        self.model, self.data, self._renderer = self._scenes[shape.key]
        self.shape, self.opts = shape, opts
        m = self.model
        self._cam_ids = [m.camera(CAMERAS[c]).id for c in self.cameras]
        self._cam = self._cam_ids[0]  # the first camera: `intrinsics`, `world_from_camera`, render()
        self._object_joint = m.joint("object_joint0")
        self._object_body = m.body("object").id
        self._grasp_site = m.site("grasp").id
        self._mocap_body = m.body("robot0:mocap2").id
        self._mocap = m.body_mocapid[self._mocap_body]
        self._welded_body = m.body("link7").id
        self._finger_joint = m.joint("right_outer_knuckle_joint")
        self._distractor_joints = [m.joint(f"distractor{i}_joint") for i in range(self.opts.num_distractors)]
        if shape.key not in self._tips:  # chosen on the scene's rest pose, once: not where it was left
            self._tips[shape.key] = self._finger_surface_points()
        self._tip_bodies, self._tip_local = self._tips[shape.key]

    # ---- state ---------------------------------------------------------------------------------
    @property
    def object_pos(self) -> np.ndarray:
        return self.data.xpos[self._object_body].copy()

    @property
    def object_rot(self) -> np.ndarray:
        return self.data.xmat[self._object_body].reshape(3, 3).copy()

    @property
    def object_yaw(self) -> float:
        r = self.object_rot
        return float(np.arctan2(r[1, 0], r[0, 0]))

    @property
    def wrist_yaw(self) -> float:
        """The wrist's turn about the vertical from the fingers-down rest pose (rad)."""
        r = self.data.xmat[self._welded_body].reshape(3, 3) @ self._rest_rotation.T
        return float(np.arctan2(r[1, 0], r[0, 0]))

    @property
    def grasp_yaw(self) -> float:
        """The wrist yaw that puts the fingers across the object's grasp axis, closest to 0."""
        return grasp_yaw(self.object_yaw, self.shape.symmetry_deg)

    @property
    def eef(self) -> np.ndarray:
        return self.data.site_xpos[self._grasp_site].copy()

    @property
    def gripper_angle(self) -> float:
        return float(self.data.qpos[self._finger_joint.qposadr[0]])

    def obs_keys(self, camera: str):
        """The LeRobot keys of `camera`'s image, depth, calibration and landmarks (lerobot_p3po.cameras)."""
        return keys_of(camera_key(camera, len(self.cameras) > 1))

    def camera_pose(self, cam_id: int) -> np.ndarray:
        """4x4 pose of a camera in the world, OpenCV axes (MuJoCo cameras look down -z, y up)."""
        t = np.eye(4)
        r = self.data.cam_xmat[cam_id].reshape(3, 3)
        t[:3, :3] = r @ np.diag([1.0, -1.0, -1.0])
        t[:3, 3] = self.data.cam_xpos[cam_id]
        return t

    @property
    def world_from_camera(self) -> np.ndarray:
        """The first camera's pose (camera0 by default)."""
        return self.camera_pose(self._cam)

    def is_success(self) -> bool:
        bottom = self.object_pos[2] - self.shape.half_height
        return bool(bottom - TABLE_TOP_Z >= self.lift_height)

    # ---- landmarks -----------------------------------------------------------------------------
    def landmarks_world(self) -> np.ndarray:
        """(L, 3) world coordinates of `landmark_names`. The object's are named in its frame turned
        by the multiple of its symmetry that brings it nearest the world's axes at reset (a cube
        turned by 80 degrees looks turned by -10: its `pp` corner is the one a person sees in +x+y,
        as correspondence can only see it); kept for the episode, so names never jump."""
        frame = self.object_rot @ _rot_z(-self._symmetry_turn)
        pts = list(self.object_pos + self.shape.top_points @ frame.T)
        for body, local in zip(self._tip_bodies, self._tip_local, strict=True):
            pts.append(self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ local)
        pts.append(self.eef)
        return np.stack(pts)

    def _finger_surface_points(self) -> tuple[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
        """For each finger (left, right): the vertex of its mesh that faces the camera best among
        those within FINGERTIP_RADIUS_M of the tip site, in the finger body's frame (it moves with
        the finger as the gripper closes). Chosen once, at the rest pose (wrist yaw 0): without
        control_yaw the gripper keeps that orientation, so the vertex stays on the camera's side."""
        m, d = self.model, self.data
        cam = d.cam_xpos[m.camera(CAMERAS["front"]).id]  # the same points whichever cameras render
        bodies, local = [], []
        mesh_geom = mujoco.mjtGeom.mjGEOM_MESH
        for finger, site in (("left_finger", "ee"), ("right_finger", "ee_2")):
            b = m.body(finger).id
            g = next(i for i in range(m.ngeom) if m.geom_bodyid[i] == b and m.geom_type[i] == mesh_geom)
            mesh = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]
            world = v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            near = np.linalg.norm(world - d.site_xpos[m.site(site).id], axis=1) < FINGERTIP_RADIUS_M
            best = world[near][np.argmin(np.linalg.norm(world[near] - cam, axis=1))]
            bodies.append(b)
            local.append(d.xmat[b].reshape(3, 3).T @ (best - d.xpos[b]))
        return tuple(bodies), tuple(local)

    def landmarks_camera(self, cam_id: int | None = None) -> np.ndarray:
        pose = self.world_from_camera if cam_id is None else self.camera_pose(cam_id)
        return geometry.world_to_camera(self.landmarks_world(), pose)

    def landmark_visibility(self, depth: np.ndarray, points_cam: np.ndarray, px: np.ndarray) -> np.ndarray:
        return geometry.landmark_visibility(depth, points_cam, px, VISIBILITY_TOLERANCE_M)

    # ---- rendering -----------------------------------------------------------------------------
    def _render_rgb_depth(self, with_depth: bool, cam_id: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        if self._renderer is None:
            try:
                self._renderer = RgbdRenderer(self.model, self.height, self.width)
            except mujoco.FatalError:  # MuJoCo chose its GL backend when imported, and none works here
                raise P3POError(
                    "MuJoCo has no OpenGL context: set MUJOCO_GL=egl (headless) before MuJoCo is imported, or "
                    "make the env through --env.type=xarm (its --env.mujoco_gl does that)"
                ) from None
        r = self._renderer
        r.update_scene(self.data, camera=self._cam if cam_id is None else cam_id)
        if not with_depth:
            return r.render().copy(), None
        rgb, depth = r.render_rgbd()  # one pass for both (render.py)
        return rgb, np.minimum(depth, self.depth_far)[..., None]

    def render(self) -> np.ndarray:
        # lerobot-eval asks for a video frame right after each step: the observation rendered that state
        # already (a third of an evaluation step's time here), so its frame is reused while the state is
        # the one it shows.
        key = self._state_key()
        if getattr(self, "_frame_key", None) != key:
            self._frame, self._frame_key = self._render_rgb_depth(False)[0], key
        return self._frame.copy()

    def _state_key(self) -> tuple:
        d = self.data
        return id(d), d.time, d.qpos.tobytes(), d.mocap_pos.tobytes(), d.mocap_quat.tobytes()

    def _get_obs(self) -> dict[str, np.ndarray]:
        obs = {"agent_pos": np.array([*self.eef, self.gripper_angle, *([self.wrist_yaw] if self.control_yaw else [])],
                                     np.float32)}
        pixels = {}
        for c, cam_id, k in zip(self.cameras, self._cam_ids, self.intrinsics_of, strict=True):
            keys = self.obs_keys(c)
            pixels[c], depth = self._render_rgb_depth(True, cam_id)
            cam_pts = self.landmarks_camera(cam_id)
            px = geometry.project(cam_pts, k)
            obs |= {
                keys.env(keys.intrinsics): k.astype(np.float32).ravel(),
                keys.env(keys.extrinsics): self.camera_pose(cam_id).astype(np.float32).ravel(),
                keys.env(keys.landmarks_px): px.astype(np.float32).ravel(),
                keys.env(keys.landmarks_visible): self.landmark_visibility(depth, cam_pts, px),
                keys.env(keys.landmarks_3d): cam_pts.astype(np.float32).ravel(),
            }
            if self.render_depth:
                obs[keys.env(keys.depth)] = depth
        if self.depth_image:
            pixels["depth"] = depth_image(depth)
        obs["pixels"] = pixels if len(pixels) > 1 else pixels[self.cameras[0]]
        self._frame, self._frame_key = pixels[self.cameras[0]].copy(), self._state_key()  # render()'s camera
        return obs

    # ---- gym API -------------------------------------------------------------------------------
    def _set_free_joint(self, joint, pos, yaw: float = 0.0) -> None:
        adr = joint.qposadr[0]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = yaw_quat(yaw)

    def _place_target(self, object_xy: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Places what else the task has on the table; returns the (xy, radius) distractors avoid."""
        return []

    def _sample_distractors(self, cube_xy: np.ndarray, avoid=()) -> list[np.ndarray]:
        """Distractors go on the table near the object (within the gripper's reach), apart from the
        object, from each other and from `avoid`, and not between the camera and the object."""
        hc, hd = self.shape.footprint_radius / np.sqrt(2.0), self.opts.distractor_half_size
        placed: list[np.ndarray] = []
        for i in range(len(self._distractor_joints)):
            for _ in range(2000):
                xy = cube_xy + self.np_random.uniform([-0.16, -0.16], [0.14, 0.10])
                if np.linalg.norm(xy - cube_xy) < (hc + hd) * 1.5 + 0.02:
                    continue
                if any(np.linalg.norm(xy - p) < 2 * hd * 1.5 + 0.02 for p in placed):
                    continue
                if any(np.linalg.norm(xy - p) < r + hd * 1.5 + 0.02 for p, r in avoid):
                    continue
                # The camera looks from +y: keep the cube unoccluded by anything in front of it.
                if xy[1] > cube_xy[1] and abs(xy[0] - cube_xy[0]) < hc + hd + 0.03:
                    continue
                placed.append(xy)
                break
            else:
                raise SceneError(
                    f"cannot place {len(self._distractor_joints)} distractors apart from the cube: "
                    f"use fewer (placed {i})"
                )
        return placed

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        # Draws happen only for the variants asked for: a plain cube keeps its seeds' scenes.
        self._use_scene(self.shapes[rng.integers(len(self.shapes))] if len(self.shapes) > 1 else self.shapes[0])
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        cube_xy = CUBE_DEFAULT_XY + rng.uniform(-self.cube_xy_range, self.cube_xy_range, size=2)
        avoid = self._place_target(cube_xy)
        for joint, xy in zip(self._distractor_joints, self._sample_distractors(cube_xy, avoid), strict=True):
            self._set_free_joint(joint, [*xy, TABLE_TOP_Z + self.opts.distractor_half_size])
        gripper = GRIPPER_DEFAULT_POS + rng.uniform(-self.gripper_xyz_range, self.gripper_xyz_range, size=3)
        yaw = np.deg2rad(rng.uniform(-self.object_yaw_range, self.object_yaw_range)) if self.object_yaw_range else 0.0
        self._set_free_joint(self._object_joint, [*cube_xy, TABLE_TOP_Z + self.shape.half_height], yaw)
        self._symmetry_turn = yaw - grasp_yaw(yaw, self.shape.symmetry_deg)
        # The weld pulls link7 onto the mocap body (gym-xarm's start pose is link7's).
        d.mocap_pos[self._mocap] = gripper
        d.mocap_quat[self._mocap] = self.gripper_rotation
        d.ctrl[:] = GRIPPER_OPEN
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=_SETTLE_SUBSTEPS)
        return self._get_obs(), {"is_success": False}

    def step(self, action):
        action = np.asarray(action, dtype=np.float64).ravel()
        n = self.action_space.shape[0]
        if action.size != n:
            raise P3POError(
                f"the env takes {n}-D actions ({'with' if n == 5 else 'without'} --env.control_yaw) but got "
                f"{action.size}-D ones: evaluate a policy trained with the same --env.control_yaw"
            )
        action = np.clip(action, -1.0, 1.0)
        m, d = self.model, self.data
        # As gym-xarm: the mocap restarts from where the arm is, plus 1/20 of the action; the wrist
        # likewise turns from its current yaw.
        d.mocap_pos[self._mocap] = d.xpos[self._welded_body] + action[:3] / 20.0
        yaw = self.wrist_yaw + YAW_STEP_RAD * action[4] if n == 5 else 0.0
        d.mocap_quat[self._mocap] = _quat_mul(yaw_quat(yaw), self.gripper_rotation)
        d.ctrl[:] = action[3]
        mujoco.mj_step(m, d, nstep=2)
        obs = self._get_obs()
        success = self.is_success()
        return obs, float(success), success, False, {"is_success": success}

    def close(self):
        self._scenes[self.shape.key] = (self.model, self.data, self._renderer)
        for key, (model, data, renderer) in self._scenes.items():
            if renderer is not None:
                renderer.close()
            self._scenes[key] = (model, data, None)
        self._renderer = None


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
