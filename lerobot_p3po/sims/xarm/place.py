"""XarmPlace: pick the object and put it on a target, a flat disc (coaster) whose position also varies.

Success (`info["is_success"]`, which also ends the episode): the object rests on the target (its
centre above the disc, its bottom on the disc's top, still) and the gripper has let go (no finger
touches it). Everything else (shapes, yaw, colours, distractors, the wrist-yaw action, depth,
landmarks) is XarmLift's; the target adds five landmarks.
"""

from __future__ import annotations

import numpy as np

from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES, LANDMARK_OBJECTS, XarmLiftEnv
from lerobot_p3po.sims.xarm.objects import CORNER_SIGNS, SceneError
from lerobot_p3po.sims.xarm.scene import CUBE_DEFAULT_XY, DEFAULT_TARGET_RGBA, TABLE_TOP_Z, TARGET_HALF_THICKNESS

# The target's landmarks: its top's centre and four points on its rim, at 45 degrees in the
# quadrants of the world's x, y (a disc has no frame of its own), named like the object's corners.
TARGET_LANDMARK_NAMES = ("target_center", *(f"target_rim_{q}" for q in CORNER_SIGNS))
PLACE_LANDMARK_NAMES = LANDMARK_NAMES + TARGET_LANDMARK_NAMES  # the lift's first: same indices
PLACE_LANDMARK_OBJECTS = LANDMARK_OBJECTS + ("target",) * len(TARGET_LANDMARK_NAMES)
# Where the target's centre is drawn, relative to the object's spawn centre: within the arm's reach
# and the camera's view, at least `_MIN_GAP` between the object's and the target's edges.
_TARGET_BOX = (np.array([-0.08, -0.06]), np.array([0.16, 0.16]))  # clear of the gripper's start, +y to the camera
_MIN_GAP = 0.04
REST_TOLERANCE_M = 0.012  # the object's bottom within this of the target's top counts as resting on it
REST_SPEED_M_S = 0.05
_GRIPPER_BODIES = ("link7", "left_outer_knuckle", "left_finger", "left_inner_knuckle", "left_hand",
                   "right_outer_knuckle", "right_finger", "right_inner_knuckle", "right_hand")


class XarmPlaceEnv(XarmLiftEnv):
    landmark_names = PLACE_LANDMARK_NAMES
    landmark_objects = PLACE_LANDMARK_OBJECTS
    task = "XarmPlace-v0"
    task_description = "Put the object on the target."

    def __init__(self, target_rgba=None, target_radius: float = 0.06, **kwargs):
        rgba = DEFAULT_TARGET_RGBA if target_rgba is None else tuple(float(c) for c in target_rgba)
        super().__init__(**kwargs, scene={"target_radius": float(target_radius), "target_rgba": rgba})
        self.target_radius = float(target_radius)

    def _use_scene(self, shape) -> None:
        super()._use_scene(shape)
        m = self.model
        self._target_body = m.body("target").id
        self._finger_geoms = {g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name in _GRIPPER_BODIES}
        self._object_geom = m.geom("object0").id

    @property
    def target_pos(self) -> np.ndarray:
        return self.data.xpos[self._target_body].copy()

    @property
    def target_top_z(self) -> float:
        return float(self.target_pos[2] + TARGET_HALF_THICKNESS)

    def _place_target(self, object_xy: np.ndarray) -> list[tuple[np.ndarray, float]]:
        lo, hi = _TARGET_BOX
        touch = self.target_radius + self.shape.footprint_radius  # nearer: the object stands on the disc
        best, best_d = None, -1.0
        for _ in range(2000):
            xy = CUBE_DEFAULT_XY + self.np_random.uniform(lo, hi)
            d = float(np.linalg.norm(xy - object_xy))
            if d > best_d:
                best, best_d = xy, d
            if d >= touch + _MIN_GAP:
                break
        # A big disc beside an object near the box's edge may not keep the full gap anywhere in the
        # box (radius 0.08 m, seed 2002): the farthest draw is taken if at least they do not touch.
        if best_d < touch:
            raise SceneError(f"no room for a target of radius {self.target_radius} m beside the object: "
                             "use a smaller --env.target_radius or --env.cube_xy_range")
        xy = best
        self.model.body_pos[self._target_body] = [*xy, TABLE_TOP_Z + TARGET_HALF_THICKNESS]
        return [(xy, self.target_radius)]

    def landmarks_world(self) -> np.ndarray:
        c = self.target_pos + [0.0, 0.0, TARGET_HALF_THICKNESS]
        r = self.target_radius / np.sqrt(2.0)
        rim = [c + [sx * r, sy * r, 0.0] for sx, sy in CORNER_SIGNS.values()]
        return np.concatenate([super().landmarks_world(), [c], rim])

    def fingers_touch_object(self) -> bool:
        d = self.data
        for i in range(d.ncon):
            a, b = d.contact[i].geom1, d.contact[i].geom2
            if self._object_geom in (a, b) and (a in self._finger_geoms or b in self._finger_geoms):
                return True
        return False

    def is_success(self) -> bool:
        pos = self.object_pos
        on_disc = np.linalg.norm(pos[:2] - self.target_pos[:2]) <= self.target_radius
        resting = abs(pos[2] - self.shape.half_height - self.target_top_z) <= REST_TOLERANCE_M
        still = np.linalg.norm(self.data.qvel[self._object_joint.dofadr[0]:][:3]) < REST_SPEED_M_S
        return bool(on_disc and resting and still and not self.fingers_touch_object())
