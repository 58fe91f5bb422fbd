"""score-keypoints' metrics on hand-computed cases (the end-to-end run is in test_propagate)."""

import numpy as np
import pytest

from lerobot_p3po.scoring import metrics
from lerobot_p3po.sims.xarm.expert import episode_phases as phases


def test_metrics_hand_computed():
    # 4 frames of one point: errors 0.5, 3, 10 px while visible; the 4th frame is occluded.
    err = np.array([0.5, 3.0, 10.0, 50.0])
    gt_vis = np.array([1, 1, 1, 0], bool)
    pred_vis = np.array([1, 1, 0, 1], bool)  # misses frame 3's visibility, flags frame 4 visible
    m = metrics(err, gt_vis, pred_vis)
    assert m["median_px"] == pytest.approx(3.0)
    assert m["within3"] == pytest.approx(2 / 3) and m["within5"] == pytest.approx(2 / 3)
    # within 1/2/4/8/16 px (strict): 1/3, 1/3, 2/3, 2/3, 3/3
    assert m["delta_avg"] == pytest.approx(np.mean([1 / 3, 1 / 3, 2 / 3, 2 / 3, 1.0]))
    assert m["oa"] == pytest.approx(0.5)
    # Jaccard per threshold: TP / (TP + FP + FN)
    #   d=1: TP1 (f1), FP: f2 (far), f4 (occluded) = 2, FN: f2, f3 = 2 -> 1/5
    #   d=2: same -> 1/5;  d=4, 8: TP2, FP1 (f4), FN1 (f3) -> 2/4;  d=16: TP2, FP1, FN1 -> 2/4
    assert m["aj"] == pytest.approx(np.mean([1 / 5, 1 / 5, 2 / 4, 2 / 4, 2 / 4]))


def test_perfect_tracks_score_perfectly():
    err = np.zeros((20, 3))
    vis = np.ones((20, 3), bool)
    vis[5:8, 1] = False
    m = metrics(err, vis, vis)
    assert m["median_px"] == 0 and m["delta_avg"] == 1 and m["oa"] == 1 and m["aj"] == 1


def test_phases_follow_the_gripper_command():
    action = np.zeros((100, 4))
    action[:30, 3] = -1
    action[30:, 3] = 1
    ph = phases(action, np.zeros(100, int))
    assert (ph[:30] == "approach").all() and (ph[30:70] == "grasp").all() and (ph[70:] == "lift").all()
