"""MetaWorld's own scripted expert (`metaworld.policies`, the one LeRobot maps to each MT50 task)
acting on the raw MetaWorld observation that LeRobot's wrapper drops (MetaworldSim.raw_obs)."""

from __future__ import annotations

import numpy as np


def run_expert_episode(env, seed: int, max_steps: int, on_step=None) -> tuple[bool, int]:
    """Runs one expert episode on a MetaworldSim; `on_step(obs, action)` sees every pair the
    recorder writes. Success is MetaWorld's own `info["success"]` (LeRobot's `is_success`)."""
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING

    expert = TASK_POLICY_MAPPING[env.task]()
    obs, _ = env.reset(seed=seed)
    for t in range(max_steps):
        action = np.clip(expert.get_action(env.raw_obs), -1.0, 1.0).astype(np.float32)
        if on_step is not None:
            on_step(obs, action)
        obs, _, terminated, truncated, info = env.step(action)
        if info.get("is_success"):
            return True, t + 1
        if terminated or truncated:
            return False, t + 1
    return False, max_steps
