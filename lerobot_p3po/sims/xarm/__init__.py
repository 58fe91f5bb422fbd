"""The XarmLift simulation (gym-xarm's scene on current MuJoCo). Importing this package registers
`--env.type=xarm` and the gym id; MuJoCo itself is imported only when an env is made."""

from gymnasium.envs.registration import register, registry

from lerobot_p3po.sims.xarm.config import GYM_NAMESPACE, XarmEnv

if f"{GYM_NAMESPACE}/XarmLift-v0" not in registry:
    register(id=f"{GYM_NAMESPACE}/XarmLift-v0", entry_point="lerobot_p3po.sims.xarm.env:XarmLiftEnv")
if f"{GYM_NAMESPACE}/XarmPlace-v0" not in registry:
    register(id=f"{GYM_NAMESPACE}/XarmPlace-v0", entry_point="lerobot_p3po.sims.xarm.place:XarmPlaceEnv")


def __getattr__(name: str):  # the env module imports MuJoCo: only when asked for
    if name in ("LANDMARK_NAMES", "XarmLiftEnv"):
        from lerobot_p3po.sims.xarm import env

        return getattr(env, name)
    raise AttributeError(name)


__all__ = ["LANDMARK_NAMES", "XarmEnv", "XarmLiftEnv"]
