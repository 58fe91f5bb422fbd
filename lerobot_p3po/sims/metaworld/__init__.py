"""LeRobot's MetaWorld, for P3-PO: `--env.type=metaworld_rgbd` (registered when this package is
imported, without importing MetaWorld or MuJoCo), the scripted expert the recorder uses with the
stock `--env.type=metaworld` as well, and generic ground-truth landmarks (env.LANDMARK_NAMES)."""

from lerobot_p3po.sims.metaworld.config import MetaworldRGBDEnv

__all__ = ["MetaworldRGBDEnv"]
