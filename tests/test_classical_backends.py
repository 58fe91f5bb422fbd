"""The classical correspondence and tracker on real renders of the xArm scene, scored against the
sim's projected landmarks. Short rollouts (the expert's first frames) keep this to seconds."""

import dataclasses

import numpy as np
import pytest

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence.classical import ClassicalCorrespondence, group_points, refine_points
from lerobot_p3po.errors import P3POError
from lerobot_p3po.imaging import build_model, channels, pinned, to_lab
from lerobot_p3po.tracking.classical import ClassicalTracker
from lerobot_p3po.sims.xarm.expert import run_expert_episode
from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES, XarmLiftEnv

# Every landmark a person can click on the first frame (the right fingertip is always hidden).
NAMES = [n for n in LANDMARK_NAMES if n != "right_fingertip"]
SEL = [LANDMARK_NAMES.index(n) for n in NAMES]
STEPS = 70  # approach: the gripper travels above the cube


def rollout(seed: int, steps: int = STEPS, **variant) -> dict[str, np.ndarray]:
    env = XarmLiftEnv(**variant)
    frames: dict[str, list] = {"rgb": [], "lm": [], "vis": []}

    def keep(obs, _action):
        frames["rgb"].append(obs["pixels"])
        frames["lm"].append(obs["landmarks_px"].reshape(-1, 2)[SEL])
        frames["vis"].append(obs["landmarks_visible"][SEL] > 0.5)

    try:
        run_expert_episode(env, seed, steps, keep)
    finally:
        env.close()
    return {k: np.stack(v) for k, v in frames.items()}


@pytest.fixture(scope="module")
def reference() -> Annotation:
    ep = rollout(0, steps=1)
    return Annotation(points=ep["lm"][0].tolist(), labels=list(NAMES), image_size=[224, 224],
                      landmarks=list(NAMES), image=ep["rgb"][0])


@pytest.fixture(scope="module")
def in_domain() -> dict:
    return rollout(1)


def test_points_group_into_cube_and_gripper(reference):
    groups = group_points(reference.points_array, (224, 224))
    assert sorted(map(sorted, (g.tolist() for g in groups))) == [[0, 1, 2, 3, 4], [5, 6]]


@pytest.mark.parametrize(
    "variant",
    [{}, {"cube_rgba": [0.6, 0.2, 0.8, 1.0]}, {"cube_half_size": 0.028}, {"num_distractors": 2}],
    ids=["in_domain", "new_colour", "small_cube", "distractors"],
)
def test_correspondence_first_frame(reference, variant):
    corr = ClassicalCorrespondence(reference)
    for seed in (3, 4):
        ep = rollout(seed, steps=1, **variant)
        err = np.linalg.norm(corr(ep["rgb"][0]) - ep["lm"][0], axis=1)
        cube, gripper = err[:5], err[5:]
        assert np.median(cube) < 2.0 and cube.max() < 4.5, (variant, err.round(2))
        assert gripper.max() < 4.0, (variant, err.round(2))


def test_tracker_follows_the_episode(reference, in_domain):
    ep = in_domain
    corr = ClassicalCorrespondence(reference)
    tracker = ClassicalTracker(reference)
    pts = corr(ep["rgb"][0])
    assert tracker.init(ep["rgb"][0], pts).all()
    track = [pts]
    for img in ep["rgb"][1:]:
        p, v = tracker.track(img)
        assert p.shape == (len(NAMES), 2) and v.shape == (len(NAMES),) and v.dtype == bool
        track.append(p)
    err = np.linalg.norm(np.stack(track) - ep["lm"], axis=-1)[ep["vis"]]
    assert np.median(err) < 2.0, np.median(err)
    assert (err < 5).mean() > 0.95, (err < 5).mean()


def test_tracker_holds_points_when_the_object_vanishes(reference, in_domain):
    ep = in_domain
    tracker = ClassicalTracker(reference)
    tracker.init(ep["rgb"][0], ep["lm"][0])
    tracker.track(ep["rgb"][1])
    blank = np.full_like(ep["rgb"][0], 128)  # everything gone: no point may jump
    before = tracker.points.copy()
    assert not tracker.lost.any()
    p, v = tracker.track(blank)
    assert not v.any() and tracker.lost.all()  # every object lost (the pipeline looks for them at once)
    assert np.abs(p - before).max() < 3.5


def test_options_are_checked_per_stage(reference):
    from lerobot_p3po.correspondence import make_correspondence
    from lerobot_p3po.tracking import make_tracker

    with pytest.raises(P3POError, match="unknown classical correspondence option"):
        make_correspondence("classical", reference, {"bogus": 1})
    with pytest.raises(P3POError, match=r"unknown classical tracker option\(s\) \['num_scales'\]"):
        make_tracker("classical", reference, {"num_scales": 9})  # a correspondence option, not the tracker's
    corr = make_correspondence("classical", reference, {"num_scales": 9})
    assert len(corr.scales) == 9
    assert make_tracker("classical", reference, {"search_px": 4}).options.search_px == 4


def turning_bar(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """96x96 grey with a red bar with a blue end, turned by `angle_deg` (counter-clockwise on screen)
    about the image centre; returns the image and the 2x3 turn."""
    import cv2

    obj = np.zeros((96, 96, 3), np.uint8)
    cv2.rectangle(obj, (30, 40), (66, 56), (200, 60, 40), -1)
    cv2.rectangle(obj, (30, 40), (40, 56), (40, 60, 200), -1)
    m = cv2.getRotationMatrix2D((48, 48), angle_deg, 1.0)
    turned = cv2.warpAffine(obj, m, (96, 96))
    inside = cv2.warpAffine((obj.sum(-1) > 0).astype(np.uint8) * 255, m, (96, 96)) > 127
    img = np.full((96, 96, 3), 128, np.uint8)
    img[inside] = turned[inside]
    return img, m


BAR_ENDS = np.array([[32, 42], [64, 54]], np.float32)  # inside two corners: no direction is flat


def test_tracker_turn_search_follows_a_turning_object_and_holds_a_still_ones_angle():
    img0, _ = turning_bar(0)
    ann = Annotation(points=BAR_ENDS.tolist(), labels=["blue_end", "red_end"], image_size=[96, 96], image=img0)
    tracker = ClassicalTracker(ann, ClassicalTracker.Options(angle_step_deg=4.0))
    tracker.init(img0, BAR_ENDS)
    for t in range(1, 21):  # 3 degrees a frame: a wrist turning at full speed
        img, m = turning_bar(3 * t)
        points, visible = tracker.track(img)
    truth = np.c_[BAR_ENDS, np.ones(2)] @ m.T
    assert np.linalg.norm(points - truth, axis=1).max() < 2.0 and visible.all()
    # Without the turn search (the default: translation and scale), the same turn is lost by pixels.
    still = ClassicalTracker(ann)
    still.init(img0, BAR_ENDS)
    for t in range(1, 21):
        points, _ = still.track(turning_bar(3 * t)[0])
    assert np.linalg.norm(points - truth, axis=1).max() > 4.0
    # An object that does not turn keeps angle 0 (the search does not drift).
    held = ClassicalTracker(ann, ClassicalTracker.Options(angle_step_deg=4.0))
    held.init(img0, BAR_ENDS)
    for _ in range(15):
        points, _ = held.track(img0)
    assert held._objects[0].angle == 0.0 and np.abs(points - BAR_ENDS).max() < 0.5


def test_motion_prediction_follows_an_object_faster_than_the_search_window():
    """A bar speeds up to 8 px a frame (a door's handle pulled open at 480 px and 80 fps): beyond the
    window's reach (2 searches of +-3 px) it is lost, unless the search starts ahead by part of the
    last motion: the default half follows it a few px behind (along the bar, where its image is
    alike), all of it exactly."""
    bar, _ = turning_bar(0)

    def frame(dx: int) -> np.ndarray:
        img = np.full((96, 200, 3), 128, np.uint8)
        img[:, dx : dx + 96][(bar != 128).any(-1)] = bar[(bar != 128).any(-1)]
        return img

    ann = Annotation(points=BAR_ENDS.tolist(), labels=["blue_end", "red_end"], image_size=[96, 200], image=frame(0))
    shifts = np.cumsum([1, 2, 3, 4, 5, 6, 7, 8, 8, 8, 8, 8])
    errors = {}
    default = ClassicalTracker.Options().motion_prior
    for prior in (0.0, default, 1.0):
        tracker = ClassicalTracker(ann, ClassicalTracker.Options(motion_prior=prior))
        tracker.init(frame(0), BAR_ENDS)
        for dx in shifts:
            points, visible = tracker.track(frame(int(dx)))
        errors[prior] = np.linalg.norm(points - (BAR_ENDS + [shifts[-1], 0]), axis=1).max()
        assert visible.all() or prior == 0.0
    assert errors[0.0] > 20.0 and errors[default] < 4.0 and errors[1.0] < 1.0, errors
    with pytest.raises(P3POError, match="motion_prior"):
        ClassicalTracker(ann, ClassicalTracker.Options(motion_prior=1.5))


def test_correspondence_turn_search_finds_a_turned_object():
    img0, _ = turning_bar(0)
    ann = Annotation(points=BAR_ENDS.tolist(), labels=["blue_end", "red_end"], image_size=[96, 96], image=img0)
    img, m = turning_bar(-70)
    truth = np.c_[BAR_ENDS, np.ones(2)] @ m.T
    turned = ClassicalCorrespondence(ann, ClassicalCorrespondence.Options(max_angle_deg=180))(img)
    assert np.linalg.norm(turned - truth, axis=1).max() < 2.0
    plain = ClassicalCorrespondence(ann)(img)  # the default: translation and scale only
    assert np.linalg.norm(plain - truth, axis=1).max() > 8.0


def test_pinned_keeps_the_directions_a_patch_constrains():
    yy, xx = np.mgrid[0:15, 0:15]
    edge = (yy >= 7).astype(np.float32)[..., None]  # one horizontal edge: pins y only
    corner = ((yy >= 7) & (xx >= 7)).astype(np.float32)[..., None]
    assert np.allclose(pinned(edge, (1.0,), 0.2), [[0, 0], [0, 1]], atol=1e-6)
    assert np.allclose(pinned(corner, (1.0,), 0.2), np.eye(2), atol=1e-6)
    assert np.allclose(pinned(np.zeros((15, 15, 1)), (1.0,), 0.2), 0)
    assert np.allclose(pinned(edge, (1.0,), 0.0), np.eye(2))  # aperture 0: no projection


def test_a_point_inside_a_face_is_refined_across_its_edge_not_along_it():
    # A teal slab on a grey table; the point 3 px below its top edge, far from its sides: its patch
    # holds one edge, so it says where the point is across the edge and nothing along it.
    img = np.full((64, 96, 3), 150, np.uint8)
    img[20:44, 10:86] = (40, 140, 130)
    lab = to_lab(img)
    truth = np.array([[48.0, 23.0]], np.float32)
    m = build_model(lab, truth, np.array([0]))
    ch = channels(lab, m.hue_ab, m.chroma)
    weights = (1.0, 1.0, 1.0) if m.hue_ab is not None else (1.0, 0.0)
    predicted = truth + [[2.0, 2.0]]
    refined, score = refine_points(m, ch, predicted, 1.0, 0.0, weights)
    assert np.isfinite(score[0])
    assert abs(refined[0, 1] - truth[0, 1]) < 0.5  # across the edge: found again
    assert abs(refined[0, 0] - predicted[0, 0]) < 1e-3  # along it: left where the object put it


def squares(spots, size: int = 96) -> np.ndarray:
    """16 px squares of the given colours at the given top-left corners, each with a white corner (a
    shape inside), on a grey size x size image."""
    img = np.full((size, size, 3), 128, np.uint8)
    for (x, y), rgb in spots:
        img[y : y + 16, x : x + 16] = rgb
        img[y : y + 4, x : x + 4] = 255
    return img


def test_a_recoloured_object_is_found_near_where_it_was_not_on_a_far_lookalike():
    """The annotated object comes back in another colour beside a look-alike of a third colour:
    colourfulness cannot tell them apart, nearness to the annotated spot does."""
    ref = squares([((20, 24), (60, 170, 160))])  # teal
    pts = np.array([[22, 26], [33, 37]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["corner", "inner"], image_size=[96, 96], image=ref)
    new = squares([((66, 66), (200, 40, 40)), ((26, 28), (230, 200, 40))])  # a far red one, a near yellow one
    found = ClassicalCorrespondence(ann)(new)
    assert np.abs(found - (pts + [6, 4])).max() < 1.5, found


def test_a_recoloured_object_is_found_where_objects_start_in_the_dataset():
    """The annotation frame had the teal square at one side of where the dataset's episodes start it;
    in a new scene a yellow square starts where they do and a red one lies beside the annotation
    frame's spot. With the dataset's starts (Annotation.starts) the prior picks the yellow one, placed
    where it is (3.6 px from the starts' centre); re-detection later in an episode
    (at_start=False), and an annotation without starts, keep the annotation frame's prior: the red one."""
    ref = squares([((20, 24), (60, 170, 160))], 128)  # teal
    pts = np.array([[22, 26], [33, 37]], np.float32)
    starts = (pts + [44, 40]).tolist()  # the episodes start it 44 px right, 40 px down, 4 px apart
    ann = Annotation(points=pts.tolist(), labels=["corner", "inner"], image_size=[128, 128], image=ref,
                     starts=[[x, y, 4.0] for x, y in starts])
    new = squares([((24, 30), (200, 40, 40)), ((67, 62), (230, 200, 40))], 128)  # red near the annotation frame's spot
    corr = ClassicalCorrespondence(ann)
    assert np.abs(corr(new) - (pts + [47, 38])).max() < 1.5  # yellow, on its own place, 3.6 px from the starts
    assert np.abs(corr(new, at_start=False) - (pts + [4, 6])).max() < 1.5  # red
    plain = ClassicalCorrespondence(dataclasses.replace(ann, starts=None))
    assert np.abs(plain(new) - (pts + [4, 6])).max() < 1.5
    off = ClassicalCorrespondence(ann, ClassicalCorrespondence.Options(start_prior_weight=0.0))
    np.testing.assert_array_equal(off(new), plain(new))


def square_and_lookalike(cover: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The object and its look-alike: red squares with a white dot, on grey; `cover` (y0, y1, x0, x1): a
    blue block over the object's dot (the point's patch)."""
    img = np.full((96, 160, 3), 128, np.uint8)
    for x in (16, 100):
        img[20:56, x : x + 36] = (200, 60, 60)
        img[24:28, x + 4 : x + 8] = 255
    if cover is not None:
        y0, y1, x0, x1 = cover
        img[y0:y1, x0:x1] = (30, 30, 160)
    return img


def test_redetection_waits_while_an_object_it_still_places_has_its_points_covered():
    """A thing passes in front of the point of an object the tracker still places (its template is
    mostly seen), beside a look-alike. The pipeline does not re-detect at once (the correspondence
    would pick the uncovered look-alike): the point is back on its own object when the cover leaves."""
    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    def scene(cover=False):  # the block over the dot is a fifth of the square
        return square_and_lookalike((16, 36, 14, 32) if cover else None)

    pts = np.array([[22, 26]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["corner"], image_size=[96, 160], image=scene())
    pipe = KeypointPipeline(ann, PipelineSettings(depth="none"))
    out = [pipe(scene(), None, None), pipe(scene(), None, None)]  # the first frame and the settling one
    for f in [scene(cover=True)] * 3 + [scene()] * 3:
        out.append(pipe(f, None, None))
        assert not pipe.tracker.lost[0]  # the tracker still places the object...
    assert not out[2].visible[0]  # ...with its point covered: flagged hidden
    assert np.abs(out[-1].points_2d[0] - pts[0]).max() < 1.5 and out[-1].visible[0]


def test_a_covered_object_waits_where_it_was_held_not_on_a_far_near_lookalike():
    """The annotated object is covered whole (the tracker loses it) while a look-alike that matches at
    0.89 of its first score lies far away (MetaWorld assembly's red peg behind the red arm, whose
    wrist matched at 0.86-0.90). Re-detection asks more of a far match (redetect_far): the point waits
    where it was held and is on its own object when the cover leaves; without that it jumps for good.
    (Not in an episode's first frames, where MetaWorld's stale reset bodies jump far.)"""
    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    def scene(cover=False):
        img = np.full((96, 160, 3), 128, np.uint8)
        img[20:56, 16:52] = (200, 60, 60)  # the object: a red square with a white dot
        img[24:28, 20:24] = 255
        img[20:56, 100:136] = (200, 60, 60)  # the look-alike: the same, and a second, smaller white dot
        img[24:28, 104:108] = 255
        img[30:32, 104:106] = 255
        if cover:
            img[12:64, 8:60] = (30, 30, 160)
        return img

    pts = np.array([[22, 26]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["corner"], image_size=[96, 160], image=scene())
    last = {}
    for far in (0.0, 0.15):
        pipe = KeypointPipeline(ann, PipelineSettings(depth="none", redetect_far=far))
        frames = [scene()] * 8 + [scene(cover=True)] * 6 + [scene()] * 6  # after the episode's first frames
        last[far] = [pipe(f, None, None) for f in frames][-1]
    assert np.abs(last[0.15].points_2d[0] - pts[0]).max() < 1.5 and last[0.15].visible[0]
    assert last[0.0].points_2d[0][0] > 90  # without it the point moved to the look-alike and stayed


def test_an_object_lost_while_it_moves_is_found_again_where_it_went():
    """A square moving 4 px a frame vanishes for 10 frames and comes back blurred (it matches at 0.86 of
    its first score), 44 px from where the tracker lost it (MetaWorld door-open's finger pads, lost as the
    hand swings the door). redetect_far counts the distance beyond what the object's last speed covers
    in the frames since: the point is on it again; measured from where it was lost, its bar (0.95) kept
    the point behind for good."""
    import cv2

    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    def scene(x, shown=True, blurred=False):
        img = np.full((96, 160, 3), 128, np.uint8)
        if shown:
            square = np.full((36, 36, 3), (200, 60, 60), np.uint8)
            square[4:8, 4:8] = 255
            img[20:56, x : x + 36] = cv2.GaussianBlur(square, (0, 0), 2.0) if blurred else square
        return img

    pts = np.array([[22, 26]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["corner"], image_size=[96, 160], image=scene(16))
    pipe = KeypointPipeline(ann, PipelineSettings(depth="none"))
    xs = range(16, 16 + 4 * 24, 4)
    out = [pipe(scene(x, shown=not 10 <= t < 20, blurred=t >= 20), None, None) for t, x in enumerate(xs)]
    assert not out[15].visible[0] and pipe.settings.redetect_far > 0
    assert np.abs(out[-1].points_2d[0] - (pts[0] + [xs[-1] - 16, 0])).max() < 1.5 and out[-1].visible[0]


def test_a_held_object_whose_point_stays_covered_is_not_moved_to_a_far_lookalike():
    """As in `test_redetection_waits_while_an_object_it_still_places_has_its_points_covered`, but the cover
    stays past `redetect_every` frames, after the episode's first frames (MetaWorld plate-slide's black
    puck under the cyan finger, beside the gripper's black wrist band). The tracker still holds the
    object, so re-detection restarts it only near where it is held (redetect_held): the point is on its
    own object when the cover leaves; without that it moves to the identical look-alike (its match beats
    redetect_far's bar) and stays."""
    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    def scene(cover=False):  # the block over the dot is a ninth of the square: the object held at ~0.6
        return square_and_lookalike((20, 32, 17, 29) if cover else None)

    pts = np.array([[22, 26]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["corner"], image_size=[96, 160], image=scene())
    last = {}
    for held in (0.0, 0.5):
        pipe = KeypointPipeline(ann, PipelineSettings(depth="none", redetect_held=held))
        frames = [scene()] * 8 + [scene(cover=True)] * 8 + [scene()] * 4
        out, held_ok = [], []
        for f in frames:
            out.append(pipe(f, None, None))
            held_ok.append(not pipe.tracker.lost[0])
        assert not out[10].visible[0] and all(held_ok)  # a covered point, its object still held
        last[held] = out[-1]
    assert np.abs(last[0.5].points_2d[0] - pts[0]).max() < 1.5 and last[0.5].visible[0]
    assert last[0.0].points_2d[0][0] > 90  # without it the point moved to the look-alike and stayed
    with pytest.raises(P3POError, match="redetect_held"):
        PipelineSettings(redetect_held=1.5).validate()


def test_settle_frames_find_an_object_that_jumps_after_the_first_frame():
    """LeRobot's MetaWorld reset frame draws a peg where the previous episode had it; from the next
    frame on it stands 24 px away. The tracker alone stays behind until re-detection looks again
    (frames later); with settle_frames=1 the correspondence looks again on frame 1 itself."""
    import cv2

    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings

    noise = np.random.default_rng(0).normal(0, 12, (96, 160, 1))
    wood = cv2.GaussianBlur((128 + noise).clip(0, 255).astype(np.uint8).repeat(3, -1), (5, 5), 1.5)

    def scene(x):  # a thin red peg with a white top on a textured floor
        img = wood.copy()
        img[20:60, x : x + 4] = (200, 60, 60)
        img[20:24, x : x + 4] = 255
        return img

    pts = np.array([[18, 30]], np.float32)
    ann = Annotation(points=pts.tolist(), labels=["peg"], image_size=[96, 160], image=scene(16))
    errors = {}
    for settle in (0, 1):
        pipe = KeypointPipeline(ann, PipelineSettings(depth="none", settle_frames=settle))
        first = pipe(scene(16), None, None)
        assert np.abs(first.points_2d[0] - pts[0]).max() < 1.5  # the first frame: where it is drawn
        out = [pipe(scene(40), None, None) for _ in range(3)]
        errors[settle] = [float(np.abs(o.points_2d[0] - (pts[0] + [24, 0])).max()) for o in out]
    assert max(errors[1]) < 1.5 and min(errors[0]) > 20.0, errors
    with pytest.raises(P3POError, match="settle_frames"):
        PipelineSettings(settle_frames=-1).validate()


def test_a_faint_tint_of_the_reference_hue_is_not_taken_for_the_recoloured_object():
    """A terracotta disc was annotated; it comes back blue, and a tan stand of the same outline
    (the reference hue, faint) lies elsewhere. The hue channel's NCC, blind to amplitude, matches the
    stand as well as the disc: the search must see that the stand holds a fraction of the hue."""
    def discs(spots):
        img = np.full((96, 128, 3), 150, np.uint8)
        yy, xx = np.mgrid[0:96, 0:128]
        for (x, y), rgb in spots:
            img[(xx - x) ** 2 + (2 * (yy - y)) ** 2 <= 14**2] = rgb  # an ellipse: a disc seen obliquely
        return img

    ref = discs([((40, 40), (190, 90, 50))])
    pts = np.array([[40, 40], [28, 40]], np.float32)  # centre and rim
    ann = Annotation(points=pts.tolist(), labels=["center", "rim"], image_size=[96, 128], image=ref)
    new = discs([((48, 44), (50, 80, 210)), ((100, 70), (170, 130, 100))])  # blue near, tan far
    truth = pts + [8, 4]
    found = ClassicalCorrespondence(ann)(new)
    assert np.abs(found - truth).max() < 1.5, found
    blind = ClassicalCorrespondence(ann, ClassicalCorrespondence.Options(hue_min_strength=0.0))(new)
    assert np.abs(blind - truth).max() > 20, blind  # without the check the stand wins


def test_a_recoloured_object_is_not_taken_for_a_row_of_touching_things_of_other_colours():
    """A teal bar was annotated; it comes back yellow a little below, and where it was lie a red and
    a blue square side by side, together of the bar's outline. Searched over the whole image, the
    colourfulness template fits the pair best (at no cost from the position prior); one coloured
    region at a time, each square alone fits it worse than the yellow bar does."""
    def scene(things):
        img = np.full((192, 256, 3), 150, np.uint8)
        for (x0, y0, x1, y1), rgb in things:
            img[y0:y1, x0:x1] = rgb
        return img

    ref = scene([((100, 80, 136, 94), (60, 170, 160))])
    pts = np.array([[117.5, 86.5], [102, 86.5], [133, 86.5]], np.float32)  # centre and both ends
    ann = Annotation(points=pts.tolist(), labels=["centre", "left", "right"], image_size=[192, 256], image=ref)
    new = scene([((100, 80, 118, 94), (210, 60, 50)), ((118, 80, 136, 94), (50, 70, 210)),
                 ((104, 96, 140, 110), (230, 200, 40))])
    truth = pts + [4, 16]
    found = ClassicalCorrespondence(ann)(new)
    assert np.abs(found - truth).max() < 3.0, found
    whole = ClassicalCorrespondence(ann, ClassicalCorrespondence.Options(each_region=False))(new)
    assert np.abs(whole - truth).max() > 12, whole  # on the pair


def test_a_distractor_touching_the_object_does_not_drag_its_points():
    """A real annotation (`lerobot-p3po annotate --from_landmarks` on frame 0 of a recorded place
    demonstration, its reference image decoded from the dataset's video). On seed 2009 with 2
    distractors a blue one stands just behind the cube in the image: the top centre's patch sees blue
    where the reference saw the table, matches poorly, and must not move the point."""
    from pathlib import Path

    from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

    ann = Annotation.load(Path(__file__).parent / "data" / "place_annotation.json")
    env = XarmPlaceEnv(num_distractors=2)
    try:
        obs, _ = env.reset(seed=2009)
    finally:
        env.close()
    truth = obs["landmarks_px"].reshape(-1, 2)[[list(env.landmark_names).index(n) for n in ann.landmarks]]
    default = ClassicalCorrespondence.Options().refine_min_score
    err = {t: np.linalg.norm(ClassicalCorrespondence(ann, ClassicalCorrespondence.Options(refine_min_score=t))(
        obs["pixels"]) - truth, axis=1) for t in (0.0, default)}
    new = err[default]
    assert err[0.0][0] > 2.0, err  # any match taken: the top centre slides 2-3 px
    assert new[0] < 1.0 and new.max() < 1.5, err


def _place_top_centre_error_while_lifted(seed: int, options: dict | None = None) -> np.ndarray:
    """The place expert's episode `seed` with 2 distractors (the benchmark's annotation) through the
    2D pipeline: the top centre's error on the frames where it has risen 8+ px above where it stood."""
    from pathlib import Path

    from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings
    from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

    ann = Annotation.load(Path(__file__).parent / "data" / "place_annotation.json")
    env = XarmPlaceEnv(num_distractors=2, render_depth=False)
    cols = [list(env.landmark_names).index(n) for n in ann.landmarks]
    frames, truth = [], []
    try:
        run_expert_episode(env, seed=seed, max_steps=230,
                           on_step=lambda obs, _: (frames.append(obs["pixels"]),
                                                   truth.append(obs["landmarks_px"].reshape(-1, 2)[cols])))
    finally:
        env.close()
    pipe = KeypointPipeline(ann, PipelineSettings(depth="none", options=options or {}))
    truth = np.array(truth)
    tracked = np.array([pipe(f, None, None).points_2d[0] for f in frames])
    risen = truth[0, 0, 1] - truth[:, 0, 1] > 8
    assert risen.sum() > 20
    return np.linalg.norm(tracked - truth[:, 0], axis=1)[risen]


@pytest.mark.parametrize("consensus", [True, False])
def test_the_tracker_follows_a_lifted_object_that_a_distractor_touched(consensus, monkeypatch):
    """On seed 2011 with 2 distractors a blue cube touches the teal one in the image, at the corner
    `object_top_corner_pp` was found on: that point's window sees blue. Unless the object's model
    keeps only the colours its points agree on, the blue cube joins its silhouette, and once the
    expert lifts the teal one the track stays with the static blue one (a policy then never sees
    the object rise: the place task's failures with distractors, RESULTS.md fifteenth session)."""
    import lerobot_p3po.imaging as imaging

    if not consensus:
        monkeypatch.setattr(imaging, "SEED_AB_CONSENSUS", np.inf)
    err = _place_top_centre_error_while_lifted(2011)
    if consensus:
        assert np.median(err) < 3.0, err
    else:
        assert np.median(err) > 8.0, err  # held where the object stood


@pytest.mark.parametrize("carry", [True, False])
def test_a_carried_object_moves_with_the_hand_that_covers_it(carry):
    """On seed 3002 with 2 distractors the expert carries the cube sideways in front of a distractor
    with the gripper covering most of it: what is left of the cube's template matches better where
    the cube was than where it is, and its track stalls there. The tracker sees that the cube has
    moved with the gripper and, while the gripper is the better seen of the two, moves it with the
    gripper (RESULTS.md sixteenth session)."""
    err = _place_top_centre_error_while_lifted(3002, None if carry else {"tracker": {"carry_ratio": 0.0}})
    assert len(err) > 40  # carried a while
    if carry:
        assert np.median(err) < 3.0, err
    else:
        assert np.median(err) > 8.0, err  # stalled behind the moving cube


def test_a_point_on_an_outline_learns_the_object_not_the_second_background_colour_behind_it():
    """MetaWorld assembly's goal, clicked from its landmark on frame 0 of the benchmark's episode 0: the peg's
    top edge, against the grey wall behind it. The click's window holds red peg and grey wall, both unlike
    the floor that the ROI's border mostly shows, and peg + wall together come out grey: the model is made
    again without the wall (a coloured peg), and the peg is found on other episodes' first frames (with the
    wall it matched the wall's edge, 38-66 px off on 10 of the benchmark's 30; RESULTS, 28th session)."""
    import json
    from pathlib import Path

    import cv2

    data = Path(__file__).parent / "data" / "mw_assembly"
    ann = Annotation.load(data / "annotation_rgbd.json")
    goal = ann.labels.index("goal")
    model = build_model(to_lab(ann.image), ann.points_array, np.array([goal]))
    assert model.hue_ab is not None and model.mask.sum() < 200, (model.mask.sum(), model.chroma)  # the peg: ~114 px
    truth = json.loads((data / "goal_truth.json").read_text())["goal_px"]
    for name, uv in truth.items():
        frame = cv2.cvtColor(cv2.imread(str(data / name)), cv2.COLOR_BGR2RGB)
        found = ClassicalCorrespondence(ann)(frame)[goal]
        assert np.linalg.norm(found - uv) < 3.0, (name, found, uv)
