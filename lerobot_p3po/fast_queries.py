"""In-memory history queries for small numeric LeRobot datasets (P3-PO's keypoint datasets).

LeRobot 0.6.1 reads every (key, history window) of a training sample through `datasets` column
indexing (`DatasetReader._query_hf_dataset`): 2-6 ms per query on this CPU, and a keypoint dataset
asks for 7 of them per sample (every observation.* column gets the 10-step history), about 1 s per
batch of 64: ten times the model's own step. For datasets without images or videos whose columns
fit in memory (a 30-episode keypoint dataset is ~1 MB), the same queries are answered from tensors
held in memory: identical values, three orders of magnitude faster. Every other dataset keeps
LeRobot's own path. Installed by the plugin's entry point (lerobot_policy_p3po).
"""

from __future__ import annotations

import math

import numpy as np
import torch

MAX_VALUES = 20_000_000  # numbers held in memory at most (80 MB of float32)
_DTYPES = {"float32": torch.float32, "float64": torch.float64, "int64": torch.int64, "int32": torch.int32,
           "bool": torch.bool}


def column_tensors(reader) -> dict[str, torch.Tensor] | None:
    """The reader's numeric columns as tensors, or None when its dataset is not eligible."""
    hf = reader.hf_dataset
    cached = reader.__dict__.get("_p3po_columns")
    if cached is not None and cached[0] is hf:
        return cached[1]
    meta = reader._meta
    cols = None
    if hf is not None and not meta.video_keys and not meta.image_keys and getattr(hf, "_indices", None) is None:
        numeric = {k: ft for k, ft in meta.features.items() if ft["dtype"] in _DTYPES and k in hf.column_names}
        size = len(hf) * sum(math.prod(ft["shape"]) for ft in numeric.values())
        if size <= MAX_VALUES:
            table = hf.data
            cols = {}
            for k, ft in numeric.items():
                values = table.column(k).to_numpy(zero_copy_only=False)
                arr = np.stack(values) if values.dtype == object else values
                cols[k] = torch.as_tensor(arr.astype(np.dtype(str(_DTYPES[ft["dtype"]]).split(".")[1]), copy=False))
    reader.__dict__["_p3po_columns"] = (hf, cols)
    return cols


def install() -> None:
    from lerobot.datasets.dataset_reader import DatasetReader

    if getattr(DatasetReader, "_p3po_fast_queries", False):
        return
    lerobot_query = DatasetReader._query_hf_dataset

    def _query_hf_dataset(self, query_indices: dict[str, list[int]]) -> dict:
        cols = column_tensors(self)
        if cols is None or any(k not in cols for k in query_indices if k not in self._meta.video_keys):
            return lerobot_query(self, query_indices)
        result = {}
        for key, q_idx in query_indices.items():
            if key in self._meta.video_keys:
                continue
            to_rel = self._absolute_to_relative_idx
            rel = q_idx if to_rel is None else [to_rel[i] for i in q_idx]
            result[key] = cols[key][rel]
        return result

    DatasetReader._query_hf_dataset = _query_hf_dataset
    DatasetReader._p3po_fast_queries = True
