"""Scripted expert for XarmLift using privileged sim state: above the object (turning the wrist to
its grasp axis when the env has --env.control_yaw), descend, close, lift.

Its phases are also how keypoint scores are broken down (`episode_phases`): approach (gripper
commanded open), grasp (the first CLOSE_STEPS steps of closing), lift (after).
"""

from __future__ import annotations

import numpy as np

from lerobot_p3po.sims.xarm.env import GRIPPER_CLOSE, GRIPPER_OPEN, XarmLiftEnv
from lerobot_p3po.sims.xarm.scene import TABLE_TOP_Z

_GAIN = 12.0  # proportional gain from position error (m) to action units (1 unit ~ 4 mm/step)
_YAW_GAIN = 4.0  # from yaw error (rad) to the yaw action
_YAW_TOLERANCE = 0.04  # rad (2.3 degrees): aligned enough to descend
_HOVER = 0.06  # approach height of the gripper centre above the cube's top face (m)
_CARRY_CLEARANCE = 0.05  # the object's bottom this far above the target's top while carried (m)
_RELEASE_HEIGHT = 0.006  # ... and this far when the fingers open
CLOSE_STEPS = 40  # a full close of the gripper takes ~40 steps: the expert closes this long before lifting


def grasp_height(env: XarmLiftEnv) -> float:
    """The gripper centre's height (world z) where the expert closes: a bit above the object's centre."""
    return float(env.object_pos[2] + max(env.shape.half_height - 0.02, 0.0) * 0.5)


class ScriptedExpert:
    def __init__(self, env: XarmLiftEnv):
        self.env = env
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self._closing = 0

    def __call__(self) -> np.ndarray:
        env = self.env
        cube, eef, h = env.object_pos, env.eef, env.shape.half_height
        grasp_z = grasp_height(env)
        hover = np.array([cube[0], cube[1], cube[2] + h + _HOVER])
        gripper = GRIPPER_OPEN
        if self.phase == "approach":
            target = hover
            aligned = not env.control_yaw or abs(env.grasp_yaw - env.wrist_yaw) < _YAW_TOLERANCE
            if np.linalg.norm((eef - hover)[:2]) < 0.006 and abs(eef[2] - hover[2]) < 0.02 and aligned:
                self.phase = "descend"
        if self.phase == "descend":
            target = np.array([cube[0], cube[1], grasp_z])
            if abs(eef[2] - grasp_z) < 0.006:
                self.phase = "close"
        if self.phase == "close":
            target, gripper = np.array([cube[0], cube[1], grasp_z]), GRIPPER_CLOSE
            self._closing += 1
            if self._closing >= CLOSE_STEPS:
                self.phase = "lift"
        if self.phase == "lift":
            gripper = GRIPPER_CLOSE
            target = np.array([eef[0], eef[1], TABLE_TOP_Z + h + env.lift_height + 0.05])
        move = np.clip(_GAIN * (target - eef), -1.0, 1.0)
        action = [*move, gripper]
        if env.control_yaw:  # hold the grasp yaw found before closing: the object turns with the hand
            if self.phase in ("approach", "descend"):
                self._yaw = env.grasp_yaw
            action.append(np.clip(_YAW_GAIN * (self._yaw - env.wrist_yaw), -1.0, 1.0))
        return np.array(action, np.float32)


class PlaceExpert(ScriptedExpert):
    """XarmPlace: the lift's grasp, then carry over the target, lower, let go and withdraw."""

    def __call__(self) -> np.ndarray:
        env = self.env
        if self.phase not in ("carry", "lower", "release", "retreat"):
            action = super().__call__()
            if self.phase != "lift":
                return action
            self.phase, self._released = "carry", 0
        eef, obj, h = env.eef, env.object_pos, env.shape.half_height
        # The hand's height that carries the object's bottom _CARRY_CLEARANCE above its own height over
        # the target's top: clear of the target and of distractors up to the object's size.
        carry_z = env.target_top_z + 2 * h + _CARRY_CLEARANCE + (eef[2] - obj[2])
        over = env.target_pos[:2] + (eef - obj)[:2]  # the object, not the hand, goes over the target
        gripper = GRIPPER_CLOSE
        if self.phase == "carry":
            target = np.array([*over, carry_z]) if eef[2] > carry_z - 0.03 else np.array([*eef[:2], carry_z])
            if np.linalg.norm(obj[:2] - env.target_pos[:2]) < 0.006:
                self.phase = "lower"
        if self.phase == "lower":
            drop = obj[2] - h - (env.target_top_z + _RELEASE_HEIGHT)  # the object's bottom above its release height
            target = np.array([*over, eef[2] - drop])
            if abs(drop) < 0.003:
                self.phase = "release"
        if self.phase == "release":
            target, gripper = eef.copy(), GRIPPER_OPEN
            self._released += 1
            if self._released >= CLOSE_STEPS:
                self.phase = "retreat"
        if self.phase == "retreat":
            target, gripper = np.array([*eef[:2], carry_z]), GRIPPER_OPEN
        move = np.clip(_GAIN * (target - eef), -1.0, 1.0)
        action = [*move, gripper]
        if env.control_yaw:
            action.append(np.clip(_YAW_GAIN * (self._yaw - env.wrist_yaw), -1.0, 1.0))
        return np.array(action, np.float32)


def expert_for(env: XarmLiftEnv) -> ScriptedExpert:
    return PlaceExpert(env) if env.task == "XarmPlace-v0" else ScriptedExpert(env)


def episode_phases(action: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
    """(T, 4) actions (of one or several episodes, `episode` (T,) their indices) -> (T,) phase names:
    approach (gripper commanded open), grasp (first CLOSE_STEPS closing steps), lift (after)."""
    episode = np.zeros(len(action), int) if episode is None else np.asarray(episode)
    phase = np.empty(len(action), dtype=object)
    for ep in np.unique(episode):
        idx = np.flatnonzero(episode == ep)
        closing = action[idx, 3] > 0
        since = np.cumsum(closing) * closing
        phase[idx] = np.where(~closing, "approach", np.where(since <= CLOSE_STEPS, "grasp", "lift"))
    return phase


def run_expert_episode(env: XarmLiftEnv, seed: int, max_steps: int, on_step=None) -> tuple[bool, int]:
    """Runs one expert episode; `on_step(obs, action)` sees every (observation, action) pair."""
    obs, _ = env.reset(seed=seed)
    expert = expert_for(env)
    for t in range(max_steps):
        action = expert()
        if on_step is not None:
            on_step(obs, action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return bool(info["is_success"]), t + 1
    return False, max_steps
