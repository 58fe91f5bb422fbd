"""The classical tracker's 3D shapes (lerobot_p3po/tracking/shape3d.py): a hand lifted to 3D on the
first frame and turned about the world's vertical follows a wrist's yaw that no turn of the image
gives, on the xArm sim's oblique camera."""

import numpy as np
import pytest

from lerobot_p3po import geometry, top_face
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings
from lerobot_p3po.sims.xarm.env import XarmLiftEnv
from lerobot_p3po.sims.xarm.expert import run_expert_episode
from lerobot_p3po.tracking.classical import ClassicalTrackerOptions
from lerobot_p3po.tracking.shape3d import Shape3D

POINTS = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip", "right_fingertip"]
LEFT, RIGHT = POINTS.index("left_fingertip"), POINTS.index("right_fingertip")


@pytest.fixture(scope="module")
def turning():
    """The expert's first 60 frames on seed 95000 (the keypoint benchmark's first turned episode: the
    wrist turns ~36 degrees over its first 20 frames), with the world's camera pose."""
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=90, control_yaw=True)
    cols = [list(env.landmark_names).index(n) for n in POINTS]
    frames = []
    run_expert_episode(env, 95000, 60, lambda obs, _a: frames.append(
        (obs["pixels"], obs["depth"][..., 0], obs["camera_intrinsics"].reshape(3, 3),
         obs["landmarks_px"].reshape(-1, 2)[cols], obs["landmarks_3d"].reshape(-1, 3)[cols],
         obs["landmarks_visible"][cols] > 0.5)))
    world = env.world_from_camera.copy()
    env.close()
    return frames, world


def _pipeline(frames, world, points=None, **tracker):
    rgb, depth, k, gt, _, _ = frames[0]
    points = gt if points is None else points
    ann = Annotation(points=points.tolist(), labels=POINTS, image_size=list(rgb.shape[:2]), object_ids=[0, 0, 0, 1, 1],
                     landmarks=POINTS, image=rgb)
    ann.top_face = top_face.face_coords(depth, k, ann.points_array, ann.image_size, ann.object_ids, world)
    ann.top_face_world = True
    pipe = KeypointPipeline(ann, PipelineSettings(options={"tracker": tracker}))
    pipe.reset()
    return pipe


def test_the_far_fingertip_is_lifted_at_the_near_one_s_height_not_at_the_palm_beside_it(turning):
    """The far finger shows a 1-2 px sliver beside the palm: a click a pixel off it reads the palm, 5+ cm
    nearer. Its 3D point is put at the near fingertip's height, within 1.5 cm of the landmark."""
    frames, world = turning
    rgb, depth, k, gt, gt3, _ = frames[0]
    u, v = np.round(gt[LEFT]).astype(int)
    near = [(du, dv) for du in (-1, 0, 1) for dv in (-1, 0, 1) if gt3[LEFT, 2] - depth[v + dv, u + du] > 0.05]
    assert near, depth[v - 1 : v + 2, u - 1 : u + 2]
    clicked = gt.copy()
    clicked[LEFT] = [u + near[0][0], v + near[0][1]]
    pipe = _pipeline(frames, world, clicked)
    pipe(rgb, depth, k, world)
    hand = pipe.tracker._objects[1]
    shape = hand.shape
    assert shape is not None
    origin = geometry.unproject(hand.centre_px[None], np.array([shape.z]), k)[0]
    lifted = origin + shape.points
    assert np.linalg.norm(lifted - gt3[3:], axis=1).max() < 0.015, (lifted, gt3[3:])


def test_a_turning_wrist_s_far_fingertip_is_followed_in_3d_where_the_image_template_loses_it(turning):
    frames, world = turning
    err = {}
    for step in (ClassicalTrackerOptions.turn_step_deg, 0.0):  # the default; no 3D shapes (the image template)
        pipe = _pipeline(frames, world, turn_step_deg=step)
        left = []
        for rgb, depth, k, gt, _, vis in frames:
            f = pipe(rgb, depth, k, world)
            if vis[LEFT]:
                left.append(np.linalg.norm(f.points_2d[LEFT] - gt[LEFT]))
        err[step] = np.median(left[20:])  # once the wrist has turned
    assert err[ClassicalTrackerOptions.turn_step_deg] < 4.0 and err[0.0] > 8.0, err


def test_a_lifted_object_s_distance_is_read_off_the_depth_image_where_its_samples_agree():
    """Shape3D.depth: a flat 10 x 10 px object lifted at 1 m, seen again at 1.2 m (its samples' image
    offsets 1/1.2 of the first frame's), reads 1.2 m; where half its samples see a surface 0.8 m behind
    (a silhouette that took in what the object started over) the readings disagree: None."""
    k = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    mask = np.ones((10, 10), bool)
    first = np.full((64, 64), 2.0, np.float32)
    first[27:37, 27:37] = 1.0
    vv, uu = np.nonzero(mask)
    origin = np.array([31.5, 31.5])
    samples = np.stack([uu + 27, vv + 27], 1) - origin
    shape = Shape3D.lift(first, k, np.array([0.0, -1.0, 0.0]), mask, np.array([27.0, 27.0]), origin, samples,
                         np.array([[29.0, 31.5], [34.0, 31.5]]))
    assert shape is not None and abs(shape.z - 1.0) < 1e-6
    farther = np.full((64, 64), 2.0, np.float32)
    farther[28:36, 28:36] = 1.2  # the object, smaller in the image by 1 / 1.2
    q = shape.offsets(shape.samples, 0.0, origin) / 1.2
    assert abs(shape.depth(farther, origin, q, 0.0) - 1.2) < 0.005
    half = farther.copy()
    half[:, 32:] = 2.0
    assert shape.depth(half, origin, q, 0.0) is None


def test_a_moving_lifted_hand_s_points_are_refined_only_towards_or_away_from_its_middle(turning):
    """The turned 3D shape puts a hand's points; their patches may only move them along the line from the
    points' middle (the fingers closing), not across it, where the far fingertip's sliver of a patch
    matched best 3 px off its landmark. With `refine_radial=False` (refined along every pinned
    direction, the tracker before) the points do move across."""
    frames, world = turning
    across = {}
    for radial in (True, False):
        pipe = _pipeline(frames, world, refine_radial=radial)
        worst = 0.0
        for rgb, depth, k, *_ in frames:
            pipe(rgb, depth, k, world)
            hand = pipe.tracker._objects[1]
            placed = np.array([hand.point(j) for j in range(len(hand.index))])  # where the shape puts them
            out = pipe.tracker.points[hand.index]  # after the refinement
            r = placed - placed.mean(0)
            r /= np.linalg.norm(r, axis=1, keepdims=True)
            d = out - placed
            worst = max(worst, float(np.abs(d[:, 0] * r[:, 1] - d[:, 1] * r[:, 0]).max()))
        across[radial] = worst
    assert across[True] < 1e-3 and across[False] > 0.5, across


def test_the_depth_image_s_fit_turns_the_hand_nearer_the_wrist_s_yaw_than_its_appearance_alone(turning):
    """The appearance score of a turn is dominated by the palm and the near finger: on seed 95000 it
    peaks past the wrist's true yaw and leaves the far fingertip off across the fingers' line. With the
    depth image's fit of the turned shape in the score (`turn_depth_weight`, the default) the tracked yaw
    is nearer the true one and the far fingertip follows (frames 20-59, once the wrist has turned:
    yaw 6.2 against 9.5 degrees, the far fingertip 3.0 against 4.4 px on this machine)."""
    frames, world = turning
    to_world = world[:3, :3]  # the fingertips' line seen in the world's horizontal plane
    yaw_err, left_err = {}, {}
    for weight in (ClassicalTrackerOptions.turn_depth_weight, 0.0):
        pipe = _pipeline(frames, world, turn_depth_weight=weight)
        tracked, true, left = [], [], []
        for rgb, depth, k, gt, gt3, vis in frames:
            f = pipe(rgb, depth, k, world)
            left.append(np.linalg.norm(f.points_2d[LEFT] - gt[LEFT]) if vis[LEFT] else np.nan)
            d = to_world @ (gt3[LEFT] - gt3[RIGHT])
            true.append(np.arctan2(d[1], d[0]))
            tracked.append(pipe.tracker._objects[1].yaw)
        off = np.angle(np.exp(1j * (np.array(tracked) - (np.array(true) - true[0]))))
        yaw_err[weight] = float(np.degrees(np.median(np.abs(off[20:]))))
        left_err[weight] = float(np.nanmedian(left[20:]))
    on = ClassicalTrackerOptions.turn_depth_weight
    assert on > 0 and yaw_err[on] < 0.75 * yaw_err[0.0], yaw_err
    assert left_err[on] < 3.5 and left_err[0.0] > 4.0, left_err
