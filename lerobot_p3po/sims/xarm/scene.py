"""Builds the xArm lift scene from gym-xarm's MJCF assets, with object variants and distractors.

gym-xarm's env classes are broken on current gymnasium/mujoco (README, the xArm env); its assets are fine,
so we load `lift.xml` with `mujoco.MjSpec` and edit the spec before compiling.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from lerobot_p3po.sims.xarm.config import CAMERAS
from lerobot_p3po.sims.xarm.objects import ObjectShape, SceneError, make_shape

TABLE_TOP_Z = 0.3425 + 0.2  # table0 body z + its half height (lift.xml)
CUBE_DEFAULT_XY = np.array([1.505, 0.2])  # gym-xarm's spawn centre: centre_of_table - (0.15, 0.10)
GRIPPER_DEFAULT_POS = np.array([1.280, 0.295, 0.735])
DEFAULT_CUBE_RGBA = (0.373, 0.678, 0.627, 1.0)  # block_mat in shared.xml
DEFAULT_CUBE_HALF_SIZE = 0.035
DEFAULT_TARGET_RGBA = (0.8, 0.45, 0.2, 1.0)  # a terracotta coaster
TARGET_HALF_THICKNESS = 0.004
# The `side` camera (config.CAMERAS) looks at the spawn area and the gripper's start from the
# table's far end (+x) and the robot's right (-y), 50 degrees fovy like camera0.
SIDE_CAMERA_POS = np.array([1.9, -0.4, 1.0])
SIDE_CAMERA_TARGET = np.array([1.4, 0.25, 0.71])
# Colours for distractors when none are given: far in hue from the default cube and from each other.
DEFAULT_DISTRACTOR_RGBA = [
    (0.85, 0.25, 0.2, 1.0),
    (0.25, 0.3, 0.85, 1.0),
    (0.9, 0.75, 0.15, 1.0),
    (0.7, 0.3, 0.75, 1.0),
    (0.95, 0.55, 0.15, 1.0),
    (0.55, 0.35, 0.2, 1.0),
]


def assets_dir() -> Path:
    spec = importlib.util.find_spec("gym_xarm")
    if spec is None or spec.origin is None:
        raise SceneError(
            "gym-xarm's scene assets are missing: run `pip install --no-deps gym-xarm` (make setup does it)"
        )
    path = Path(spec.origin).parent / "tasks" / "assets"
    if not (path / "lift.xml").is_file():
        raise SceneError(f"{path}/lift.xml not found: reinstall with `pip install --no-deps gym-xarm`")
    return path


@dataclass(frozen=True)
class SceneOptions:
    cube_rgba: tuple[float, float, float, float] = DEFAULT_CUBE_RGBA  # the object's colour, any shape
    shape: ObjectShape = make_shape("cube", DEFAULT_CUBE_HALF_SIZE)
    num_distractors: int = 0
    distractor_rgba: tuple[tuple[float, float, float, float], ...] | None = None
    distractor_half_size: float = 0.025
    target_radius: float | None = None  # the place task's target: a flat disc (coaster) on the table
    target_rgba: tuple[float, float, float, float] = DEFAULT_TARGET_RGBA
    image_height: int = 224
    image_width: int = 224

    def validate(self) -> None:
        if len(self.cube_rgba) != 4 or not all(0.0 <= c <= 1.0 for c in self.cube_rgba):
            raise SceneError(f"cube_rgba must be 4 numbers in [0, 1], got {list(self.cube_rgba)}")
        self.shape.validate()
        if self.target_radius is not None:
            if not self.shape.footprint_radius <= self.target_radius <= 0.12:
                raise SceneError(f"target_radius={self.target_radius} m: use {self.shape.footprint_radius:.3f}-0.12 "
                                 "(the object must fit on it, the gripper reach round it)")
            if len(self.target_rgba) != 4 or not all(0.0 <= c <= 1.0 for c in self.target_rgba):
                raise SceneError(f"target_rgba must be 4 numbers in [0, 1], got {list(self.target_rgba)}")
        if self.num_distractors < 0:
            raise SceneError(f"num_distractors must be >= 0, got {self.num_distractors}")
        if self.distractor_rgba is not None:
            if len(self.distractor_rgba) < self.num_distractors:
                raise SceneError(
                    f"{self.num_distractors} distractors but only {len(self.distractor_rgba)} colours in "
                    "distractor_rgba: give one [r,g,b,a] per distractor"
                )
            for c in self.distractor_rgba:
                if len(c) != 4 or not all(0.0 <= x <= 1.0 for x in c):
                    raise SceneError(f"each distractor_rgba entry must be 4 numbers in [0, 1], got {list(c)}")
        elif self.num_distractors > len(DEFAULT_DISTRACTOR_RGBA):
            raise SceneError(
                f"num_distractors={self.num_distractors}: give distractor_rgba for more than "
                f"{len(DEFAULT_DISTRACTOR_RGBA)} distractors"
            )
        if not (32 <= self.image_height <= 2048 and 32 <= self.image_width <= 2048):
            raise SceneError(
                f"observation size {self.image_width}x{self.image_height} is impossible: use 32-2048 px"
            )

    def distractor_colours(self) -> list[tuple[float, ...]]:
        src = self.distractor_rgba if self.distractor_rgba is not None else DEFAULT_DISTRACTOR_RGBA
        return [tuple(c) for c in src[: self.num_distractors]]


def _set_object_geom(spec: mujoco.MjSpec, shape: ObjectShape) -> None:
    """The scene's cube geom `object0` becomes `shape`, with the cube's physics kept."""
    geom = spec.geom("object0")
    geom.type = getattr(mujoco.mjtGeom, f"mjGEOM_{shape.geom.upper()}")
    geom.quat = list(shape.quat)
    if shape.geom == "mesh":
        mesh = spec.add_mesh()
        mesh.name = f"{shape.name}_mesh"
        mesh.uservert = shape.vertices.ravel().tolist()
        geom.meshname = mesh.name
    else:
        geom.size = list(shape.size) + [0.0] * (3 - len(shape.size))
    spec.site("object_site").size = [shape.half_length, shape.grasp_half_width, shape.half_height]


def _look_at_quat(pos: np.ndarray, target: np.ndarray) -> list[float]:
    """Quaternion of a MuJoCo camera at `pos` looking at `target` with the world's z up in its image
    (MuJoCo cameras look along their -z, with y up)."""
    z = (pos - target) / np.linalg.norm(pos - target)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([x, np.cross(z, x), z], axis=1).ravel())
    return quat.tolist()


def build_model(opts: SceneOptions) -> mujoco.MjModel:
    opts.validate()
    spec = mujoco.MjSpec.from_file(str(assets_dir() / "lift.xml"))
    # Added after camera0, so camera0 keeps its id; a camera changes no physics.
    cam = spec.worldbody.add_camera()
    cam.name, cam.fovy = CAMERAS["side"], 50.0
    cam.pos, cam.quat = SIDE_CAMERA_POS.tolist(), _look_at_quat(SIDE_CAMERA_POS, SIDE_CAMERA_TARGET)
    spec.material("block_mat").rgba = list(opts.cube_rgba)  # the geom's own rgba is ignored
    _set_object_geom(spec, opts.shape)
    if opts.target_radius is not None:  # static: reset moves it through model.body_pos
        mat = spec.add_material()
        mat.name, mat.rgba = "target_mat", list(opts.target_rgba)
        body = spec.worldbody.add_body()
        body.name, body.pos = "target", [1.5, 0.0, TABLE_TOP_Z + TARGET_HALF_THICKNESS]
        geom = body.add_geom()
        geom.name, geom.type = "target_geom", mujoco.mjtGeom.mjGEOM_CYLINDER
        geom.size = [opts.target_radius, TARGET_HALF_THICKNESS, 0.0]
        geom.material, geom.condim, geom.friction = mat.name, 4, [1, 1, 1]
    for i, rgba in enumerate(opts.distractor_colours()):
        mat = spec.add_material()
        mat.name = f"distractor{i}_mat"
        mat.rgba = list(rgba)
        mat.specular, mat.shininess = 0.5, 0.9
        body = spec.worldbody.add_body()
        body.name = f"distractor{i}"
        body.pos = [1.8, -0.3 + 0.1 * i, TABLE_TOP_Z + opts.distractor_half_size]  # moved on reset
        body.add_freejoint().name = f"distractor{i}_joint"
        geom = body.add_geom()
        geom.name = f"distractor{i}_geom"
        geom.type = mujoco.mjtGeom.mjGEOM_BOX
        geom.size = [opts.distractor_half_size] * 3
        geom.material = mat.name
        geom.density = 2000
        geom.condim = 4
        geom.friction = [1, 1, 1]
    model = spec.compile()
    model.vis.global_.offwidth = max(opts.image_width, 640)
    model.vis.global_.offheight = max(opts.image_height, 480)
    model.vis.quality.offsamples = 0  # no MSAA: 2x faster renders, and depth edges stay crisp
    return model
