"""The XarmLift simulation. Importing this package registers the gym id and `--env.type=xarm`."""

import os

# Headless rendering: EGL works out of the box here (Mesa); respect a user's own choice.
os.environ.setdefault("MUJOCO_GL", "egl")

from gymnasium.envs.registration import register, registry  # noqa: E402

from lerobot_p3po.env.config import GYM_NAMESPACE, XarmEnv  # noqa: E402
from lerobot_p3po.env.xarm_lift import LANDMARK_NAMES, XarmLiftEnv  # noqa: E402

if f"{GYM_NAMESPACE}/XarmLift-v0" not in registry:
    register(id=f"{GYM_NAMESPACE}/XarmLift-v0", entry_point="lerobot_p3po.env.xarm_lift:XarmLiftEnv")

__all__ = ["LANDMARK_NAMES", "XarmEnv", "XarmLiftEnv"]
