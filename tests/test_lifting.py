"""Lifting 2D points to 3D with depth (lerobot_p3po.lifting): holes, the far plane, which surface a
point on a depth edge belongs to, and a tracked point's depth under an occluder and on the move."""

import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.lifting import PointLifter, lift_points

K = geometry.intrinsics_from_fovy(50.0, 64, 64)


def edge_depth():
    """A near surface (0.80 m) on the left half of the image, a far one (1.00 m) on the right."""
    d = np.full((64, 64), 1.0, np.float32)
    d[:, :32] = 0.8
    return d


def test_plain_surface_back_projects_exactly():
    d = np.full((64, 64), 0.9, np.float32)
    pts = np.array([[10.0, 20.0], [40.5, 33.0]])
    p3, ok = lift_points(pts, d, K)
    assert ok.all()
    np.testing.assert_allclose(p3, geometry.unproject(pts, np.full(2, 0.9), K), atol=1e-5)


def test_holes_and_far_plane_are_skipped_or_flagged():
    d = np.full((64, 64), 0.9, np.float32)
    d[18:23, 8:13] = 0.0  # a hole under the first point, all of its 5x5 window
    d[30:33, 30:33] = 100.0  # the far plane under the centre of the second point's window
    d[0:5, 50:55] = np.nan
    p3, ok = lift_points(np.array([[10.0, 20.0], [31.0, 31.0], [52.0, 2.0]]), d, K)
    assert ok.tolist() == [False, True, False]
    assert np.isnan(p3[0]).all() and np.isnan(p3[2]).all()
    assert abs(p3[1, 2] - 0.9) < 1e-6  # the far-plane pixels were ignored, not averaged in


def test_edge_point_takes_the_surface_at_its_own_pixel():
    # The window straddles the edge; the point's pixel (u=33) sees the far surface.
    p3, _ = lift_points(np.array([[33.0, 30.0], [30.0, 30.0]]), edge_depth(), K)
    assert abs(p3[0, 2] - 1.0) < 1e-6 and abs(p3[1, 2] - 0.8) < 1e-6


def test_edge_point_follows_its_last_depth_then_its_object():
    pts = np.array([[33.0, 30.0]])
    near_prev, _ = lift_points(pts, edge_depth(), K, prefer_depth=np.array([0.81]))
    assert abs(near_prev[0, 2] - 0.8) < 1e-6  # a tracked point stays on the surface it was on
    mask = np.zeros((64, 64), bool)
    mask[:, :32] = True  # the point's object is the near surface (e.g. a cube against the table)
    on_object, _ = lift_points(pts, edge_depth(), K, object_mask=mask)
    assert abs(on_object[0, 2] - 0.8) < 1e-6
    both, _ = lift_points(pts, edge_depth(), K, prefer_depth=np.array([0.99]), object_mask=mask)
    assert abs(both[0, 2] - 1.0) < 1e-6  # the last depth wins over the mask


def lift_frames(depths, pts):
    """Runs a PointLifter (one object: all of `pts`) over the depth maps; the depths it lifted each frame."""
    lifter = PointLifter([np.arange(len(pts))])
    rgb = np.full((64, 64, 3), 128, np.uint8)
    vis = np.ones(len(pts), bool)
    return [lifter(rgb, pts, vis, d, K)[0][:, 2].copy() for d in depths]


def test_a_resting_point_keeps_its_depth_while_an_occluder_s_slanted_side_comes_over_it():
    # A table at 1.04 m; a finger comes in from the right, one pixel a frame, over the point at u=32:
    # its side slopes from 1.035 m at its edge to 1.00 m 4 px in (no depth gap a window could cut at).
    pts = np.array([[32.0, 32.0], [12.0, 32.0]])
    frames = []
    for edge in range(40, 24, -1):
        d = np.full((64, 64), 1.04, np.float32)
        cols = np.arange(64)
        d[:, cols >= edge] = np.maximum(1.035 - 0.01 * (cols[cols >= edge] - edge), 1.0)
        frames.append(d)
    z = np.array(lift_frames(frames, pts))
    assert np.abs(z[:, 1] - 1.04).max() < 1e-6  # the uncovered point reads its table
    assert np.abs(z[:, 0] - 1.04).max() < 0.006, z[:, 0]  # not walked out onto the finger (1.00)


def test_a_tracked_point_follows_its_surface_when_it_moves_in_depth():
    # A surface sloping 4 mm a pixel across the window comes 5 mm nearer every frame.
    pts = np.array([[32.0, 32.0]])
    slope = 0.004 * (np.arange(64) - 32)[None, :]
    frames = [np.broadcast_to(1.0 - 0.005 * t + slope, (64, 64)).astype(np.float32) for t in range(20)]
    z = np.array(lift_frames(frames, pts))[:, 0]
    truth = 1.0 - 0.005 * np.arange(20)
    assert np.abs(z - truth).max() < 0.006, z - truth
