"""Pushing a keypoint dataset to the Hugging Face Hub with LeRobot's own `LeRobotDataset.push_to_hub`.

    python -m lerobot_p3po.hub --dataset.root=DST_DIR --repo_id=USER/NAME [--private=false]

(`lerobot-p3po propagate ... --push_to_hub=true` calls the same function, and re-running it after a
failed push finds the finished output and pushes again without recomputing.)

What goes up: the dataset folder as LeRobot uploads it (meta/, data/, videos/), the annotation
under `p3po/` (its JSON and reference PNG, written by propagate), and the card: LeRobot's template
with our README (keypoint columns, annotation image, pipeline settings) as its description. LeRobot
then tags the commit with its codebase version (`v3.0`): without that tag `LeRobotDataset(repo_id)`
cannot load the dataset back (it asks the Hub for the newest compatible version tag).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import re
from dataclasses import dataclass
from pathlib import Path

from lerobot_p3po.dataset.columns import INFO_ANNOTATION, KEYPOINTS, read_info
from lerobot_p3po.errors import P3POError, parse_flags

log = logging.getLogger("lerobot_p3po.hub")
PAPER = "https://arxiv.org/abs/2412.06784"


def check_repo_id(repo_id: str, flag: str) -> None:
    if not re.fullmatch(r"[A-Za-z0-9][\w.-]*/[A-Za-z0-9][\w.-]*", repo_id or "") or repo_id.startswith("local/"):
        raise P3POError(f"{flag}={repo_id or '(empty)'} is not a Hub repo id: give USER/NAME (your Hub user or org)")


def card_description(root: Path) -> str:
    """Our README (written by propagate) without its YAML header: LeRobot's card writes its own."""
    readme = root / "README.md"
    text = readme.read_text() if readme.is_file() else ""
    return re.sub(r"\A---\n.*?\n---\n", "", text, flags=re.S).strip()


def _without_images(info):
    """A copy of the dataset info for the card only: LeRobot prints info.json into it, and the
    annotation's base64 PNG (kept in meta/info.json for the policy) would be most of the card; the
    PNG is a file of its own under p3po/."""
    info = copy.deepcopy(info)
    ann = ((info.features.get(KEYPOINTS) or {}).get("info") or {}).get(INFO_ANNOTATION) or {}
    for key in [k for k in ann if "base64" in k]:
        ann[key] = "(see p3po/ in this repository)"
    return info


def push(root: str | Path, repo_id: str, private: bool = False) -> None:
    """Uploads the dataset at `root` as `repo_id` (a dataset repo), its card and its version tag."""
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    check_repo_id(repo_id, "--repo_id")
    info = read_info(root, "pass the folder `lerobot-p3po propagate` wrote")
    if KEYPOINTS not in info["features"]:
        raise P3POError(f"{root} has no {KEYPOINTS} column: push the output of `lerobot-p3po propagate`")
    ds = LeRobotDataset(repo_id, root=root)
    ds.meta.info = _without_images(ds.meta.info)  # in memory only: the files uploaded are those on disk
    try:
        ds.push_to_hub(tags=["p3po", "keypoints"], license="apache-2.0", tag_version=True, private=private,
                       dataset_description=card_description(root), paper=PAPER)
    except Exception as e:  # network, auth, quota...: one line; the dataset on disk is complete and kept
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise P3POError(f"pushing {root} to {repo_id} failed ({reason}): fix that and re-run the same command "
                        "(the dataset is complete on disk; nothing is recomputed)") from None
    print(f"pushed {root} -> https://huggingface.co/datasets/{repo_id} (tagged {CODEBASE_VERSION})")


@dataclass
class _DatasetRoot:
    root: str = ""  # the keypoint dataset written by `lerobot-p3po propagate`


@dataclass
class PushConfig:
    dataset: _DatasetRoot = dataclasses.field(default_factory=_DatasetRoot)
    repo_id: str = ""  # USER/NAME on the Hub
    private: bool = False


def main(argv: list[str] | None = None) -> int:
    cfg = parse_flags(PushConfig, argv)
    if not cfg.dataset.root:
        raise P3POError("pass --dataset.root=DST_DIR (the output of `lerobot-p3po propagate`)")
    push(cfg.dataset.root, cfg.repo_id, cfg.private)
    return 0


if __name__ == "__main__":
    import sys

    try:
        sys.exit(main(sys.argv[1:]))
    except P3POError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
