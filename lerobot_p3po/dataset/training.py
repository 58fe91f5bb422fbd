"""What P3-PO trains on, held in memory: a few numbers per frame (the keypoints, the actions, the
state), so training runs at the speed of the model, not of the dataset reader.

LeRobot 0.6.1 builds each training sample by asking its dataset for every `observation.*` column's
history and the action chunk (one `datasets` column query each, 2-6 ms here) and by decoding every
video of the dataset at the sample's frame (27-65 ms per item), whatever the policy reads. A point
policy reads neither videos nor most columns. So p3po asks LeRobot for no history at all (its
delta indices are None: one row per sample), and:

  - `TrainingFrames` reads the columns it needs once from the dataset's parquet files and answers
    each batch's history and action-chunk queries by indexing tensors (the same values and the
    same edge padding as LeRobot's own queries, tested);
  - `read_only(meta, keys)` narrows the features of the metadata object of the dataset being
    trained (this one instance, in memory) to what the policy reads, so its reader decodes no
    video. Nothing of LeRobot is patched: another dataset, or another policy's, is untouched.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from lerobot_p3po.dataset.columns import read_columns
from lerobot_p3po.errors import P3POError


def read_only(meta, keys: set[str]) -> None:
    """Keep in `meta` (a LeRobotDatasetMetadata) only the camera features among `keys`: its dataset
    then decodes no other camera. Numeric columns are kept (they cost one parquet row)."""
    feats = meta.info.features
    kept = {k: f for k, f in feats.items() if f["dtype"] not in ("video", "image") or k in keys}
    if len(kept) != len(feats):
        meta.info = dataclasses.replace(meta.info, features=kept)


class TrainingFrames:
    """Columns of every frame of a dataset as tensors, indexed by LeRobot's absolute frame `index`."""

    def __init__(self, columns: dict[str, np.ndarray], index: np.ndarray, episode: np.ndarray):
        # Copies: arrow hands read-only arrays, and torch wants to own what it indexes.
        self.columns = {k: torch.from_numpy(np.array(v, np.float32)).reshape(len(index), -1)
                        for k, v in columns.items()}
        index = np.array(index, np.int64)
        self.row_of = torch.full((int(index.max()) + 1,), -1, dtype=torch.long)
        self.row_of[torch.as_tensor(index)] = torch.arange(len(index))
        # Each frame's episode bounds [start, end) in absolute indices: history queries stop there.
        # One pass over the rows (a dataset may hold thousands of episodes).
        _, ep = np.unique(episode, return_inverse=True)
        lo = np.full(ep.max() + 1, np.iinfo(np.int64).max)
        hi = np.full(ep.max() + 1, -1)
        np.minimum.at(lo, ep, index)
        np.maximum.at(hi, ep, index)
        self.start, self.end = torch.as_tensor(lo[ep]), torch.as_tensor(hi[ep] + 1)

    @classmethod
    def from_meta(cls, meta, keys: list[str]) -> TrainingFrames:
        """Loads `keys` of the dataset on disk at meta.root (what lerobot-train is training on)."""
        missing = [k for k in keys if k not in meta.features]
        if missing:
            raise P3POError(f"the dataset has no {', '.join(missing)} column: run `lerobot-p3po propagate` on it")
        try:
            cols = read_columns(meta.root, [*keys, "index", "episode_index"])
        except (OSError, ValueError) as e:
            raise P3POError(f"cannot read the parquet files of {meta.root} ({e}): p3po trains on a local copy "
                            "of the dataset (not --dataset.streaming)") from None
        return cls({k: cols[k] for k in keys}, cols["index"], cols["episode_index"])

    def gather(self, key: str, index: torch.Tensor, offsets: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """Values of `key` at frames index + offset (B, T, D), clamped to each frame's episode as
        LeRobot does, and the (B, T) mask of offsets that fall outside the episode."""
        index = index.reshape(-1).long().cpu()
        rows = self.row_of[index]
        if (rows < 0).any():
            raise P3POError("the batch holds frame indices this dataset does not have: train on the dataset "
                            "the policy was built with")
        q = index[:, None] + torch.as_tensor(offsets)[None]
        lo, hi = self.start[rows][:, None], self.end[rows][:, None]
        pad = (q < lo) | (q >= hi)
        q = torch.minimum(torch.maximum(q, lo), hi - 1)
        return self.columns[key][self.row_of[q]], pad
