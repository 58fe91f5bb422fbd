"""`--policy.type=p3po`. Importing this package registers the config; LeRobot finds P3POPolicy and
make_p3po_pre_post_processors in the sibling modeling_/processor_ modules by name."""

from lerobot_p3po.policies.p3po.configuration_p3po import P3POConfig

__all__ = ["P3POConfig"]
