"""`lerobot-p3po visualize` on any propagated dataset: real robot data has no ground-truth landmarks
(crosses are drawn only where they exist), and bad input is one `error:` line."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import BIN, run, run_ok

from lerobot_p3po.dataset.columns import LANDMARKS_3D, LANDMARKS_PX, LANDMARKS_VISIBLE

SIZE, FRAMES, SCALE = 64, 12, 3
NAMES = ("square_center", "square_corner")


def picture(episode: int, t: int) -> np.ndarray:
    """Grey with a red square that moves 1 px a frame."""
    img = np.full((SIZE, SIZE, 3), 110, np.uint8)
    x0, y0 = 16 + t + 4 * episode, 20
    img[y0:y0 + 14, x0:x0 + 14] = (210, 40, 40)
    return img


def make_source(root: Path) -> Path:
    """A sim-like dataset: video and the square's landmarks as ground truth (the corner's runs ahead
    of the square, so its cross shows beside the tracked point instead of under it)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        "observation.image": {"dtype": "video", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["a", "b"]},
        LANDMARKS_PX: {"dtype": "float32", "shape": (4,), "names": [f"{n}.{c}" for n in NAMES for c in "uv"]},
        LANDMARKS_VISIBLE: {"dtype": "float32", "shape": (2,), "names": list(NAMES)},
    }
    ds = LeRobotDataset.create("local/vis_src", fps=10, features=feats, root=root, use_videos=True)
    for e in range(2):
        for t in range(FRAMES):
            x0 = 16 + t + 4 * e
            ds.add_frame({"observation.image": picture(e, t), "action": np.zeros(2, np.float32),
                          LANDMARKS_PX: np.array([x0 + 6.5, 26.5, x0 + t, 20], np.float32),
                          LANDMARKS_VISIBLE: np.ones(2, np.float32), "task": "look"})
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> tuple[Path, Path]:
    """(propagated with the landmark columns, the same without them: what real robot data looks like)."""
    from lerobot.datasets.dataset_tools import remove_feature
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    base = tmp_path_factory.mktemp("vis")
    src = make_source(base / "src")
    ann = base / "ann.json"
    run_ok([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/vis_src", f"--dataset.root={src}",
            f"--output={ann}", f"--from_landmarks={','.join(NAMES)}"])
    dst = base / "dst"
    run_ok([BIN / "lerobot-p3po", "propagate", "--dataset.repo_id=local/vis_src", f"--dataset.root={src}",
            f"--annotation={ann}", "--output.repo_id=local/vis_dst", f"--output.root={dst}", "--depth=none"])
    stripped = base / "no_landmarks"
    gone = [k for k in (LANDMARKS_PX, LANDMARKS_VISIBLE, LANDMARKS_3D)
            if k in json.loads((dst / "meta" / "info.json").read_text())["features"]]
    remove_feature(LeRobotDataset("local/vis_dst", root=dst), gone, output_dir=stripped, repo_id="local/vis_real")
    assert LANDMARKS_PX not in json.loads((stripped / "meta" / "info.json").read_text())["features"]
    return dst, stripped


def visualize(root: Path, out: Path, *flags: str):
    return run([BIN / "lerobot-p3po", "visualize", f"--dataset.root={root}", f"--output={out}", *flags])


def read_mp4(path: Path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as f:
        return [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]


def test_dataset_without_landmarks(datasets, tmp_path):
    _, stripped = datasets
    out = tmp_path / "ep1.mp4"
    r = visualize(stripped, out, "--episode=1")
    assert r.returncode == 0, r.stderr[-2000:]
    frames = read_mp4(out)
    assert len(frames) == FRAMES and frames[0].shape == (SIZE * SCALE, SIZE * SCALE, 3)
    import cv2

    png = cv2.imread(str(out.with_suffix(".png")))
    assert png is not None and png.shape == (SIZE * SCALE, SIZE * SCALE, 3)


def test_crosses_only_where_the_ground_truth_exists(datasets, tmp_path):
    import cv2

    with_lm, stripped = datasets
    pngs = {}
    for name, root, flags in [("crosses", with_lm, ()), ("none", with_lm, ("--show_ground_truth=false",)),
                              ("stripped", stripped, ())]:
        run_ok([BIN / "lerobot-p3po", "visualize", f"--dataset.root={root}", f"--output={tmp_path / name}.mp4",
                *flags])
        pngs[name] = cv2.imread(str(tmp_path / f"{name}.png")).astype(int)
    assert np.abs(pngs["crosses"] - pngs["none"]).max() > 100  # the crosses are drawn
    assert np.abs(pngs["stripped"] - pngs["none"]).mean() < 1.0  # without ground truth: no crosses


@pytest.mark.parametrize("flags, message", [
    (["--episode=7"], "episode 7 is not in"),
    (["--episod=1"], "unrecognized arguments: --episod=1"),
])
def test_bad_input_is_one_line_error(datasets, tmp_path, flags, message):
    _, stripped = datasets
    out = tmp_path / "x.mp4"
    r = visualize(stripped, out, *flags)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert message in lines[0] and "Traceback" not in r.stderr
    assert not out.exists()
