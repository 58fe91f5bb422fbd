"""LeRobot plugin entry point: LeRobot imports this module at start-up (its name is the
distribution's name). Importing it registers `--env.type=xarm`, `--env.type=metaworld_rgbd` and
`--policy.type=p3po`, and changes nothing else in LeRobot or the process (tests/test_plugin.py)."""

import lerobot_p3po.sims.metaworld  # noqa: F401  (registers the metaworld_rgbd env)
import lerobot_p3po.sims.xarm  # noqa: F401  (registers the xarm env)

try:
    import lerobot_p3po.policies.p3po  # noqa: F401  (registers the p3po policy)
except ModuleNotFoundError as e:  # the policy package may be absent in a partial checkout
    if e.name and not e.name.startswith("lerobot_p3po.policies"):
        raise
