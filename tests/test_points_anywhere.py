"""Points clicked anywhere propagate: on the table, the flat background, the arm and the image border
(corners included). Whatever the page accepts gives keypoints on every frame, inside the image,
flagged not visible where nothing can be tracked, and never a crash."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers import BIN, run_ok

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence.classical import ClassicalCorrespondence
from lerobot_p3po.dataset.columns import KEYPOINTS, KEYPOINTS_2D, KEYPOINTS_VISIBLE, read_columns
from lerobot_p3po.tracking.classical import ClassicalTracker

SIZE = 224
# On the xArm's first frame: the first three crashed the tracker once (flat background, the table's
# back edge, background beside it), then flat table, the upper arm and three image corners. They
# lie far apart, so each is an object of its own, as when clicked alone.
POINTS = [[60, 80], [100, 120], [150, 90], [100, 170], [190, 60], [0, 0], [223, 223], [223, 0]]
BACKGROUND = 0  # [60, 80] lies on flat, untextured background in every episode


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """Two episodes of the real recorder (the scripted expert needs its full episodes to succeed)."""
    base = tmp_path_factory.mktemp("anywhere")
    root = base / "xarm"
    run_ok([BIN / "lerobot-p3po", "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_anywhere",
            f"--dataset.root={root}", "--num_episodes=2", "--seed=0"], timeout=600)
    return root


def annotate(root: Path, points: list, out: Path) -> Path:
    run_ok([BIN / "lerobot-p3po", "annotate", "--dataset.repo_id=local/xarm_anywhere", f"--dataset.root={root}",
            f"--output={out}", f"--points={json.dumps(points)}"])
    return out


def test_far_apart_points_are_objects_of_their_own():
    from lerobot_p3po.imaging import group_points

    assert len(group_points(np.array(POINTS, np.float32), (SIZE, SIZE))) == len(POINTS)


@pytest.mark.slow
@pytest.mark.parametrize("depth", ["dataset", "none"])
def test_propagate_points_clicked_anywhere(recorded, tmp_path, depth):
    points = POINTS
    ann = annotate(recorded, points, tmp_path / "ann.json")
    dst = tmp_path / "dst"
    run_ok([BIN / "lerobot-p3po", "propagate", "--dataset.repo_id=local/xarm_anywhere", f"--dataset.root={recorded}",
            f"--annotation={ann}", "--output.repo_id=local/dst", f"--output.root={dst}", f"--depth={depth}"],
           timeout=600)
    info = json.loads((dst / "meta" / "info.json").read_text())
    d = read_columns(dst, [KEYPOINTS, KEYPOINTS_2D, KEYPOINTS_VISIBLE, "episode_index"])
    k, n = len(points), info["total_frames"]
    assert d[KEYPOINTS].shape == (n, 3 * k) and d[KEYPOINTS_2D].shape == (n, 2 * k)
    assert d[KEYPOINTS_VISIBLE].shape == (n, k) and len(np.unique(d["episode_index"])) == 2
    assert all(np.isfinite(d[c]).all() for c in (KEYPOINTS, KEYPOINTS_2D, KEYPOINTS_VISIBLE))
    uv = d[KEYPOINTS_2D].reshape(n, k, 2)
    assert uv.min() >= 0 and uv.max() <= SIZE - 1, (uv.min(), uv.max())  # every frame, inside the image
    if depth == "none":
        assert (d[KEYPOINTS].reshape(n, k, 3)[..., 2] == 0).all()
    # Flat background has nothing to track: held where it was clicked, flagged not visible.
    np.testing.assert_array_equal(uv[:, BACKGROUND], np.broadcast_to(points[BACKGROUND], (n, 2)))
    assert not d[KEYPOINTS_VISIBLE][:, BACKGROUND].any()


def frame(t: int) -> np.ndarray:
    """64x64 flat grey with two textured squares: one moving away from the top-left corner, one
    moving out through the right border (2 px a frame)."""
    img = np.full((64, 64, 3), 128, np.uint8)
    blocks = np.random.default_rng(0).random((4, 4)) > 0.5  # 4 px blocks, not periodic: one true match
    pattern = np.kron(blocks, np.ones((4, 4), bool))[..., None]
    for (x0, y0), colour in (((t // 2, t // 2), (200, 40, 40)), ((40 + 2 * t, 40), (40, 40, 200))):
        tex = np.where(pattern, colour, 255 - np.array(colour)).astype(np.uint8)
        xs, ys = np.arange(x0, x0 + 16), np.arange(y0, y0 + 16)
        inx, iny = xs < 64, ys < 64
        img[np.ix_(ys[iny], xs[inx])] = tex[np.ix_(iny, inx)]
    return img


def test_tracker_with_a_corner_point_and_flat_background():
    """The image corner (on an object there) is tracked; a point on flat background is held and
    flagged; an object leaving the image is flagged, its points kept inside; nothing crashes."""
    pts = np.array([[0, 0], [50, 12], [44, 44], [52, 50]], np.float32)  # corner, background, exiting square
    ann = Annotation(points=pts.tolist(), labels=["corner", "bg", "out0", "out1"], image_size=[64, 64],
                     image=frame(0))
    found = ClassicalCorrespondence(ann)(frame(0))
    assert np.abs(found - pts).max() < 0.5  # the background point too: it stays where it was clicked
    tracker = ClassicalTracker(ann)
    assert tracker.init(frame(0), pts).tolist() == [True, False, True, True]
    for t in range(1, 30):
        p, v = tracker.track(frame(t))
        assert np.isfinite(p).all() and p.min() >= 0 and p.max() <= 63, (t, p)
        assert abs(p[0, 0] - t // 2) < 1.0 and abs(p[0, 1] - t // 2) < 1.0, (t, p[0])  # the corner's object
        assert p[1].tolist() == [50.0, 12.0] and not v[1]
    assert not v[2:].any()  # the exiting square is gone
    # An object whose box has left the image altogether (an empty crop before): held and flagged.
    tracker._objects[2].centre_px[:] = (-100.0, -100.0)
    p, v = tracker.track(frame(30))
    assert not v[2] and np.isfinite(p).all() and p.min() >= 0 and p.max() <= 63
