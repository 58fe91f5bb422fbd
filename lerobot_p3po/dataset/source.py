"""Finding a dataset from its repo id the way LeRobot 0.6.1 does (LeRobotDatasetMetadata.__init__):

  1. `--dataset.root` when given;
  2. LeRobot's local folder HF_LEROBOT_HOME/<repo_id> (where lerobot-record writes by default),
     then outputs/datasets/<repo_id> (where `lerobot-p3po record` does);
  3. a snapshot already downloaded into LeRobot's Hub cache (HF_LEROBOT_HOME/hub), at the codebase
     version tag LeRobot loads (v3.0) - found without network, so HF_HUB_OFFLINE=1 works;
  4. otherwise, with network, LeRobot downloads it (LeRobotDataset(repo_id)); offline, a one-line
     error says to download it with network or to pass --dataset.root.

The result is a folder: every later step passes it as `root=`, so nothing else touches the Hub.
"""

from __future__ import annotations

import os
from pathlib import Path

from lerobot_p3po.errors import P3POError


def _is_dataset(path: Path) -> bool:
    return (path / "meta" / "info.json").is_file()


def offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def cached_snapshot(repo_id: str) -> Path | None:
    """The complete snapshot of `repo_id` in LeRobot's Hub cache, or None (no network used)."""
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import LocalEntryNotFoundError
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.utils import constants

    try:
        path = Path(snapshot_download(repo_id, repo_type="dataset", revision=CODEBASE_VERSION,
                                      cache_dir=constants.HF_LEROBOT_HUB_CACHE, local_files_only=True))
    except (LocalEntryNotFoundError, ValueError, OSError):
        return None
    # LeRobot fetches meta/ first and the data later: a meta-only snapshot is not a dataset yet.
    return path if _is_dataset(path) and (path / "data").is_dir() else None


def locate_dataset(repo_id: str, root: str | os.PathLike | None, flag: str = "--dataset") -> Path:
    """The local folder of a LeRobotDataset given as `--<flag>.repo_id` and/or `--<flag>.root`."""
    from lerobot.utils import constants  # read at call time: HF_LEROBOT_HOME is LeRobot's, as it resolved it

    if root:
        path = Path(root).expanduser()
        if not _is_dataset(path):
            raise P3POError(f"{path} is not a LeRobot dataset (no meta/info.json): check {flag}.root")
        return path
    if not repo_id:
        raise P3POError(f"pass {flag}.repo_id=USER/NAME (or {flag}.root=DIR)")
    local = Path(constants.HF_LEROBOT_HOME) / repo_id
    for path in (local, Path("outputs/datasets") / repo_id):
        if _is_dataset(path):
            return path
    snap = cached_snapshot(repo_id)
    if snap is not None:
        return snap
    if offline():
        raise P3POError(f"{repo_id} is not in LeRobot's cache ({local} or {constants.HF_LEROBOT_HUB_CACHE}) and "
                        f"HF_HUB_OFFLINE=1: run once with network to download it, or pass {flag}.root=DIR")
    return download(repo_id, flag)


def download(repo_id: str, flag: str) -> Path:
    """LeRobot's own download (metadata, then data and videos) into its Hub cache."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    try:
        return Path(LeRobotDataset(repo_id).root)
    except Exception as e:  # the Hub's errors are many (network, auth, a missing version tag): one line each
        reason = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise P3POError(f"cannot download {repo_id} from the Hub ({reason}): check the repo id and the "
                        f"network, or pass {flag}.root=DIR") from None
