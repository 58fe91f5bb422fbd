"""Scripted expert for XarmLift using privileged sim state: above the cube, descend, close, lift.

Its phases are also how keypoint scores are broken down (`episode_phases`): approach (gripper
commanded open), grasp (the first CLOSE_STEPS steps of closing), lift (after).
"""

from __future__ import annotations

import numpy as np

from lerobot_p3po.sims.xarm.env import GRIPPER_CLOSE, GRIPPER_OPEN, XarmLiftEnv
from lerobot_p3po.sims.xarm.scene import TABLE_TOP_Z

_GAIN = 12.0  # proportional gain from position error (m) to action units (1 unit ~ 4 mm/step)
_HOVER = 0.06  # approach height of the gripper centre above the cube's top face (m)
CLOSE_STEPS = 40  # a full close of the gripper takes ~40 steps: the expert closes this long before lifting


class ScriptedExpert:
    def __init__(self, env: XarmLiftEnv):
        self.env = env
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self._closing = 0

    def __call__(self) -> np.ndarray:
        env = self.env
        cube, eef, h = env.cube_pos, env.eef, env.opts.cube_half_size
        grasp_z = cube[2] + max(h - 0.02, 0.0) * 0.5  # grasp a bit above the cube's centre
        hover = np.array([cube[0], cube[1], cube[2] + h + _HOVER])
        gripper = GRIPPER_OPEN
        if self.phase == "approach":
            target = hover
            if np.linalg.norm((eef - hover)[:2]) < 0.006 and abs(eef[2] - hover[2]) < 0.02:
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
        return np.append(move, gripper).astype(np.float32)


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
    expert = ScriptedExpert(env)
    for t in range(max_steps):
        action = expert()
        if on_step is not None:
            on_step(obs, action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return bool(info["is_success"]), t + 1
    return False, max_steps
