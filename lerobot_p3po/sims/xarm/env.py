"""XarmLift: gym-xarm's lift task as a Gymnasium env on current MuJoCo, with depth, camera
calibration, object variants, distractors and ground-truth landmarks.

Task: lift the cube. Success (`info["is_success"]`, which also terminates the episode): the
cube's bottom face is at least `lift_height` (default 5 cm) above the table top.

Observations (dict):
  pixels             (H, W, 3) uint8   RGB from `camera0`
  agent_pos          (4,) float32      gripper centre xyz in the world frame (m) + finger joint (rad)
  depth              (H, W, 1) float32 metric z-depth (m) from `camera0`, clipped at `depth_far`
                                       (only when render_depth=True)
  camera_intrinsics  (9,) float32      K, row-major, OpenCV pixel convention
  camera_extrinsics  (16,) float32     world_from_camera 4x4, row-major, OpenCV camera axes
  landmarks_px       (2L,) float32     ground-truth landmark pixels [u0, v0, u1, v1, ...]
  landmarks_visible  (L,) float32      1 where the landmark is not occluded (see `landmark_visibility`)
  landmarks_3d       (3L,) float32     ground-truth landmark positions in the camera frame (m, OpenCV
                                       axes), visible or not: the keypoint oracle's input

Actions: Box(-1, 1, (4,)): xyz moves of the gripper (1/20 of the action is added to the mocap
target each step, as in gym-xarm) and the gripper command (+1 closes, -1 opens).
"""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.errors import P3POError
from lerobot_p3po.sims.xarm.scene import (
    CUBE_DEFAULT_XY,
    GRIPPER_DEFAULT_POS,
    TABLE_TOP_Z,
    SceneError,
    SceneOptions,
    build_model,
)

# The fixed, ordered list of ground-truth landmarks. Cube corners are named by the signs of
# their (x, y) in the cube's own frame. A fingertip is a point ON its finger's surface near the tip
# (the scene's own `ee` sites lie inside the finger meshes, so the depth test would call them
# hidden by their own finger on most frames): see _finger_surface_points.
LANDMARK_NAMES = (
    "cube_top_center",
    "cube_top_corner_pp",
    "cube_top_corner_pm",
    "cube_top_corner_mm",
    "cube_top_corner_mp",
    "left_fingertip",
    "right_fingertip",
    "gripper_center",
)
LANDMARK_OBJECTS = ("cube",) * 5 + ("gripper",) * 3  # the object each landmark lies on
_CORNER_SIGNS = {"pp": (1, 1), "pm": (1, -1), "mm": (-1, -1), "mp": (-1, 1)}
# A landmark is visible when no surface lies more than this in front of it, in a 3x3 pixel
# neighbourhood of its projection. 1 cm: a landmark on a face of the cube is within ~4 mm (one
# pixel footprint at ~1 m, times the slope of the face) of the rendered surface, while every
# occluder in this scene (fingers, arm, other cubes) is thicker than 1 cm.
VISIBILITY_TOLERANCE_M = 0.01
FINGERTIP_RADIUS_M = 0.015  # a fingertip landmark lies on the finger's surface within this of its tip
GRIPPER_OPEN, GRIPPER_CLOSE = -1.0, 1.0
_SETTLE_SUBSTEPS = 200  # arm and cube come to rest on reset (0.4 s of sim)


class XarmLiftEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        observation_height: int = 224,
        observation_width: int = 224,
        render_depth: bool = True,
        cube_rgba: tuple[float, ...] | list[float] | None = None,
        cube_half_size: float | None = None,
        cube_xy_range: float = 0.05,
        gripper_xyz_range: float = 0.05,
        num_distractors: int = 0,
        distractor_rgba: list[list[float]] | None = None,
        lift_height: float = 0.05,
        depth_far: float = 4.0,
        render_mode: str = "rgb_array",
    ):
        # Unset variants keep SceneOptions' defaults (the scene's own cube).
        variants = {"image_height": observation_height, "image_width": observation_width,
                    "num_distractors": num_distractors}
        if cube_rgba is not None:
            variants["cube_rgba"] = tuple(float(c) for c in cube_rgba)
        if cube_half_size is not None:
            variants["cube_half_size"] = float(cube_half_size)
        if distractor_rgba:
            variants["distractor_rgba"] = tuple(tuple(float(x) for x in c) for c in distractor_rgba)
        opts = SceneOptions(**variants)
        if not 0.0 <= cube_xy_range <= 0.15:
            raise SceneError(f"cube_xy_range={cube_xy_range} m leaves the table's reach: use 0-0.15")
        self.opts = opts
        self.model = build_model(opts)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)  # camera pose etc. are valid before the first reset
        self.render_mode = render_mode
        self.render_depth = render_depth
        self.cube_xy_range = float(cube_xy_range)
        self.gripper_xyz_range = float(gripper_xyz_range)
        self.lift_height = float(lift_height)
        self.depth_far = float(depth_far)
        self.height, self.width = observation_height, observation_width
        self._renderer: mujoco.Renderer | None = None

        m = self.model
        self._cam = m.camera("camera0").id
        self._cube_joint = m.joint("object_joint0")
        self._cube_geom = m.geom("object0").id
        self._grasp_site = m.site("grasp").id
        self._tip_bodies, self._tip_local = self._finger_surface_points()
        self._mocap_body = m.body("robot0:mocap2").id
        self._mocap = m.body_mocapid[self._mocap_body]
        self._welded_body = m.body("link7").id
        self._finger_joint = m.joint("right_outer_knuckle_joint")
        self._distractor_joints = [m.joint(f"distractor{i}_joint") for i in range(opts.num_distractors)]
        self.intrinsics = geometry.intrinsics_from_fovy(float(m.cam_fovy[self._cam]), self.height, self.width)
        self.gripper_rotation = np.array([0.0, 1.0, 0.0, 0.0])
        # The mocap weld must hold link7 exactly at the mocap pose (zero relative pose), as
        # gym-xarm's mocap.reset does; the compiled default keeps the MJCF's initial offset.
        for i in np.flatnonzero(m.eq_type == mujoco.mjtEq.mjEQ_WELD):
            m.eq_data[i, 3:6] = 0.0
            m.eq_data[i, 6:10] = [1.0, 0.0, 0.0, 0.0]

        h, w, n_lm = self.height, self.width, len(LANDMARK_NAMES)
        box = gym.spaces.Box
        spaces = {
            "pixels": box(0, 255, (h, w, 3), np.uint8),
            "agent_pos": box(-10.0, 10.0, (4,), np.float32),
            "camera_intrinsics": box(-1e6, 1e6, (9,), np.float32),
            "camera_extrinsics": box(-1e6, 1e6, (16,), np.float32),
            "landmarks_px": box(-1e6, 1e6, (2 * n_lm,), np.float32),
            "landmarks_visible": box(0.0, 1.0, (n_lm,), np.float32),
            "landmarks_3d": box(-1e6, 1e6, (3 * n_lm,), np.float32),
        }
        if render_depth:
            spaces["depth"] = box(0.0, self.depth_far, (h, w, 1), np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self.action_space = box(-1.0, 1.0, (4,), np.float32)
        self.task_description = "Lift the cube."
        self.task = "XarmLift-v0"
        self._init_cube_z = TABLE_TOP_Z + opts.cube_half_size

    # ---- state ---------------------------------------------------------------------------------
    @property
    def cube_pos(self) -> np.ndarray:
        return self.data.geom_xpos[self._cube_geom].copy()

    @property
    def cube_rot(self) -> np.ndarray:
        return self.data.geom_xmat[self._cube_geom].reshape(3, 3).copy()

    @property
    def eef(self) -> np.ndarray:
        return self.data.site_xpos[self._grasp_site].copy()

    @property
    def gripper_angle(self) -> float:
        return float(self.data.qpos[self._finger_joint.qposadr[0]])

    @property
    def world_from_camera(self) -> np.ndarray:
        """4x4 pose of camera0 in the world, OpenCV axes (MuJoCo cameras look down -z, y up)."""
        t = np.eye(4)
        r = self.data.cam_xmat[self._cam].reshape(3, 3)
        t[:3, :3] = r @ np.diag([1.0, -1.0, -1.0])
        t[:3, 3] = self.data.cam_xpos[self._cam]
        return t

    def is_success(self) -> bool:
        bottom = self.cube_pos[2] - self.opts.cube_half_size
        return bool(bottom - TABLE_TOP_Z >= self.lift_height)

    # ---- landmarks -----------------------------------------------------------------------------
    def landmarks_world(self) -> np.ndarray:
        """(L, 3) world coordinates of LANDMARK_NAMES."""
        c, r, h = self.cube_pos, self.cube_rot, self.opts.cube_half_size
        pts = [c + r @ np.array([0.0, 0.0, h])]
        for name in LANDMARK_NAMES[1:5]:
            sx, sy = _CORNER_SIGNS[name.rsplit("_", 1)[1]]
            pts.append(c + r @ np.array([sx * h, sy * h, h]))
        for body, local in zip(self._tip_bodies, self._tip_local, strict=True):
            pts.append(self.data.xpos[body] + self.data.xmat[body].reshape(3, 3) @ local)
        pts.append(self.eef)
        return np.stack(pts)

    def _finger_surface_points(self) -> tuple[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
        """For each finger (left, right): the vertex of its mesh that faces the camera best among
        those within FINGERTIP_RADIUS_M of the tip site, in the finger body's frame (it moves with
        the finger as the gripper closes). Chosen once, at the rest pose: the gripper keeps its
        orientation during the task, so the vertex stays on the camera's side."""
        m, d = self.model, self.data
        cam = d.cam_xpos[self._cam]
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

    def landmarks_camera(self) -> np.ndarray:
        return geometry.world_to_camera(self.landmarks_world(), self.world_from_camera)

    def landmark_visibility(self, depth: np.ndarray, points_cam: np.ndarray, px: np.ndarray) -> np.ndarray:
        return geometry.landmark_visibility(depth, points_cam, px, VISIBILITY_TOLERANCE_M)

    # ---- rendering -----------------------------------------------------------------------------
    def _render_rgb_depth(self, with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self.height, self.width)
            except mujoco.FatalError:  # MuJoCo chose its GL backend when imported, and none works here
                raise P3POError(
                    "MuJoCo has no OpenGL context: set MUJOCO_GL=egl (headless) before MuJoCo is imported, or "
                    "make the env through --env.type=xarm (its --env.mujoco_gl does that)"
                ) from None
        r = self._renderer
        r.update_scene(self.data, camera=self._cam)
        rgb = r.render().copy()
        depth = None
        if with_depth:
            r.enable_depth_rendering()
            depth = r.render().copy()
            r.disable_depth_rendering()
            depth = np.minimum(depth, self.depth_far).astype(np.float32)[..., None]
        return rgb, depth

    def render(self) -> np.ndarray:
        return self._render_rgb_depth(False)[0]

    def _get_obs(self) -> dict[str, np.ndarray]:
        rgb, depth = self._render_rgb_depth(True)
        cam_pts = self.landmarks_camera()
        px = geometry.project(cam_pts, self.intrinsics)
        obs = {
            "pixels": rgb,
            "agent_pos": np.append(self.eef, self.gripper_angle).astype(np.float32),
            "camera_intrinsics": self.intrinsics.astype(np.float32).ravel(),
            "camera_extrinsics": self.world_from_camera.astype(np.float32).ravel(),
            "landmarks_px": px.astype(np.float32).ravel(),
            "landmarks_visible": self.landmark_visibility(depth, cam_pts, px),
            "landmarks_3d": cam_pts.astype(np.float32).ravel(),
        }
        if self.render_depth:
            obs["depth"] = depth
        return obs

    # ---- gym API -------------------------------------------------------------------------------
    def _set_free_joint(self, joint, pos) -> None:
        adr = joint.qposadr[0]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]

    def _sample_distractors(self, cube_xy: np.ndarray) -> list[np.ndarray]:
        """Distractors go on the table near the cube (within the gripper's reach), apart from the
        cube and from each other, and not between the camera and the cube."""
        hc, hd = self.opts.cube_half_size, self.opts.distractor_half_size
        placed: list[np.ndarray] = []
        for i in range(len(self._distractor_joints)):
            for _ in range(2000):
                xy = cube_xy + self.np_random.uniform([-0.16, -0.16], [0.14, 0.10])
                if np.linalg.norm(xy - cube_xy) < (hc + hd) * 1.5 + 0.02:
                    continue
                if any(np.linalg.norm(xy - p) < 2 * hd * 1.5 + 0.02 for p in placed):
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
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        rng = self.np_random
        cube_xy = CUBE_DEFAULT_XY + rng.uniform(-self.cube_xy_range, self.cube_xy_range, size=2)
        self._set_free_joint(self._cube_joint, [*cube_xy, self._init_cube_z])
        for joint, xy in zip(self._distractor_joints, self._sample_distractors(cube_xy), strict=True):
            self._set_free_joint(joint, [*xy, TABLE_TOP_Z + self.opts.distractor_half_size])
        gripper = GRIPPER_DEFAULT_POS + rng.uniform(-self.gripper_xyz_range, self.gripper_xyz_range, size=3)
        # The weld pulls link7 onto the mocap body (gym-xarm's start pose is link7's).
        d.mocap_pos[self._mocap] = gripper
        d.mocap_quat[self._mocap] = self.gripper_rotation
        d.ctrl[:] = GRIPPER_OPEN
        mujoco.mj_forward(m, d)
        mujoco.mj_step(m, d, nstep=_SETTLE_SUBSTEPS)
        return self._get_obs(), {"is_success": False}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(4), -1.0, 1.0)
        m, d = self.model, self.data
        # As gym-xarm: the mocap restarts from where the arm is, plus 1/20 of the action.
        d.mocap_pos[self._mocap] = d.xpos[self._welded_body] + action[:3] / 20.0
        d.mocap_quat[self._mocap] = self.gripper_rotation
        d.ctrl[:] = action[3]
        mujoco.mj_step(m, d, nstep=2)
        obs = self._get_obs()
        success = self.is_success()
        return obs, float(success), success, False, {"is_success": success}

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
