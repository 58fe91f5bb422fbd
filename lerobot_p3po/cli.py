"""`lerobot-p3po <command> [--dotted.flags]`: the product's command line (draccus flags, as LeRobot)."""

from __future__ import annotations

import importlib
import sys

from lerobot_p3po.errors import P3POError

COMMANDS = {
    "record": ("lerobot_p3po.sims.record", "record scripted-expert demonstrations of the xArm sim"),
    "annotate": ("lerobot_p3po.annotation.page", "click K points on one frame (browser page or --points)"),
    "propagate": ("lerobot_p3po.processors.propagate", "propagate the points to every frame, lift to 3D"),
    "score-keypoints": ("lerobot_p3po.scoring", "score propagated keypoints against sim ground truth"),
    "visualize": ("lerobot_p3po.visualize", "render an episode with its tracked points (mp4)"),
    "push": ("lerobot_p3po.hub", "push a propagated dataset to the Hub (LeRobot's push_to_hub, version tag, card)"),
}


def usage() -> str:
    lines = ["usage: lerobot-p3po <command> [--flag=value ...]", "", "commands:"]
    lines += [f"  {name:<16} {doc}" for name, (_, doc) in COMMANDS.items()]
    lines += ["", "`lerobot-p3po <command> --help` lists a command's flags."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command '{name}': use one of {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    try:
        result = module.main(rest)
    except P3POError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished work is kept; re-run the same command to resume", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
