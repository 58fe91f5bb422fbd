"""The in-memory history queries return exactly what LeRobot's own reader returns."""

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

import lerobot_policy_p3po  # noqa: F401  (installs the fast path)
from lerobot_p3po.fast_queries import column_tensors


def test_fast_queries_match_lerobot(tmp_path):
    feats = {
        "observation.keypoints": {"dtype": "float32", "shape": (6,), "names": None},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (3,), "names": None},
    }
    ds = LeRobotDataset.create("local/num", fps=10, features=feats, root=tmp_path / "num", use_videos=False)
    rng = np.random.default_rng(0)
    for length in (7, 12):
        for _ in range(length):
            ds.add_frame({k: rng.normal(size=f["shape"]).astype(np.float32) for k, f in feats.items()} | {"task": "t"})
        ds.save_episode()
    ds.finalize()
    dt = {"observation.keypoints": [-0.3, -0.2, -0.1, 0.0], "observation.state": [-0.1, 0.0],
          "action": [i / 10 for i in range(-3, 5)]}
    ds = LeRobotDataset("local/num", root=tmp_path / "num", delta_timestamps=dt)
    reader = ds.reader
    assert column_tensors(reader) is not None  # eligible: numeric only
    fast = [ds[i] for i in range(len(ds))]
    reader.__dict__["_p3po_columns"] = (reader.hf_dataset, None)  # force LeRobot's own path
    slow = [ds[i] for i in range(len(ds))]
    for a, b in zip(fast, slow, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            if isinstance(a[k], torch.Tensor):
                assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
            else:
                assert a[k] == b[k], k
    # padding at episode starts and ends is LeRobot's (copies of the edge frame + *_is_pad)
    assert fast[0]["action_is_pad"][:3].all() and not fast[0]["action_is_pad"][3:].any()
