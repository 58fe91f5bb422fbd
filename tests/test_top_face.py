"""The top face of a resting object, measured from the sim's depth (lerobot_p3po/top_face.py), and the
pipeline placing an annotation's corners on it."""

import numpy as np
import pytest

from lerobot_p3po import geometry, top_face
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings
from lerobot_p3po.sims.xarm.env import XarmLiftEnv

POINTS = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip", "right_fingertip"]


def _reset(env, seed):
    return _view(env, env.reset(seed=seed)[0])


def _view(env, obs):
    """(rgb, depth, intrinsics, the POINTS' true pixels) of an observation."""
    cols = [list(env.landmark_names).index(n) for n in POINTS]
    k = obs["camera_intrinsics"].reshape(3, 3)
    return obs["pixels"], obs["depth"][..., 0], k, obs["landmarks_px"].reshape(-1, 2)[cols]


def _turn_in_table(face, env):
    """The face's long side's turn about the table's vertical, in the world, degrees."""
    along = env.world_from_camera[:3, :3] @ face.axes[0]
    return np.degrees(np.arctan2(along[1], along[0]))


@pytest.mark.parametrize("seed", [3, 11, 24])
def test_a_turned_box_or_cube_is_measured_to_a_degree_and_a_few_millimetres(seed):
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    rgb, depth, k, gt = _reset(env, seed)
    face = top_face.measure(depth, k, gt[0])
    assert face is not None
    shape = env.shape
    assert np.allclose(sorted(face.half), sorted([shape.half_length, shape.grasp_half_width]), atol=0.004)
    yaw = np.degrees(env.object_yaw)
    sym = 90.0 if shape.name == "cube" else 180.0  # the long side's direction says the yaw up to this
    err = (_turn_in_table(face, env) - yaw + sym / 2) % sym - sym / 2
    assert abs(err) < 1.5, (shape.name, yaw, err)
    # each corner of the measured face projects within a pixel of the ground truth's nearest corner
    corners = np.stack([geometry.project(face.points(np.array([[1.0, 1.0]]), t), k)[0] for t in range(4)])
    for name in ("object_top_corner_pp", "object_top_corner_mm"):
        c = gt[POINTS.index(name)]
        assert np.linalg.norm(corners - c, axis=1).min() < 1.0


@pytest.mark.parametrize("name", ["cylinder", "prism"])
def test_a_disc_or_hexagon_is_a_flat_top_but_no_rectangle_and_the_table_and_thin_air_no_face(name):
    env = XarmLiftEnv(object=name)
    rgb, depth, k, gt = _reset(env, 0)
    face = top_face.measure(depth, k, gt[0])
    assert face is not None and not face.rectangle  # its sides do not say how it is turned
    assert not face.cut  # nothing above it: not taken for a covered rectangle
    centre = env.landmarks_camera()[list(env.landmark_names).index("object_top_center")]
    # its centre and height they do: within 5 mm (the near rim's wall, within FLAT_M of the top, pulls
    # it toward the camera by 1-5 mm), within half a pixel in the image
    assert np.linalg.norm(face.centre - centre) < 0.005 and abs((face.centre - centre) @ face.normal) < 0.001
    assert np.linalg.norm(geometry.project(face.centre[None], k)[0] - gt[0]) < 0.5
    assert top_face.measure(depth, k, gt[0] + [0, 40]) is None  # the table in front of it
    assert top_face.measure(depth, k, np.array([-5.0, 10.0])) is None  # outside the image


def test_a_lying_capsule_s_top_is_a_stadium_and_boxes_discs_and_hexagons_are_none():
    """The flat band along a lying capsule's top has rounded ends: its pixels stay away from its
    rectangle's corners (boxes' and cubes' reach them), and it is elongated (discs and hexagons are not)."""
    kinds = {}
    for name in ("capsule", "box", "cube", "cylinder", "prism"):
        env = XarmLiftEnv(object=name, object_yaw_range=90)
        faces = [top_face.measure(d, k, gt[0]) for d, k, gt in (_reset(env, s)[1:] for s in range(3000, 3004))]
        kinds[name] = [(f.stadium, f.rectangle) for f in faces]
    assert kinds["capsule"] == [(True, False)] * 4, kinds
    assert kinds["box"] == kinds["cube"] == [(False, True)] * 4, kinds
    assert kinds["cylinder"] == kinds["prism"] == [(False, False)] * 4, kinds


def _annotation(env, seed):
    rgb, depth, k, gt = _reset(env, seed)
    ann = Annotation(points=gt.tolist(), labels=POINTS, image_size=list(rgb.shape[:2]), object_ids=[0, 0, 0, 1, 1],
                     landmarks=POINTS, image=rgb)
    ann.top_face = top_face.face_coords(depth, k, ann.points_array, ann.image_size, ann.object_ids)
    return ann


def test_the_annotation_keeps_each_top_face_point_s_place_and_survives_its_file(tmp_path):
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    ann = _annotation(env, 0)  # seed 0 draws the box
    centre, pp, mm, left, right = ann.top_face
    assert left is None and right is None  # the fingertips lie on no top face
    assert np.allclose(centre[:2], [0, 0], atol=0.05) and np.allclose(np.abs(pp[:2]), 1, atol=0.06)
    assert np.allclose(np.abs(mm[:2]), 1, atol=0.06) and np.sign(pp[0]) == -np.sign(mm[0])
    assert 0.4 < centre[2] < 0.55  # the box's 4.9 x 10.5 cm top
    back = Annotation.load(ann.save(tmp_path / "a.json"))
    assert back.top_face == ann.top_face
    bad = ann.to_dict()
    bad["top_face"] = [[0.0, 0.0]] * 5
    with pytest.raises(Exception, match="top_face must hold one"):
        Annotation.from_dict(bad).validate()


@pytest.mark.parametrize("seed", [1, 11])  # cubes turned 20-40 degrees, on which a box's template misplaces corners
def test_the_pipeline_puts_a_box_s_corners_on_a_turned_cube_s_corners(seed):
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    ann = _annotation(env, 0)
    rgb, depth, k, gt = _reset(env, seed)
    err = {}
    for on in (True, False):
        pipe = KeypointPipeline(ann, PipelineSettings(top_faces=on))
        pipe.reset()
        frame = pipe(rgb, depth, k)
        err[on] = np.linalg.norm(frame.points_2d[:3] - gt[:3], axis=1).max()
    assert err[True] < 0.5 and err[False] > 3.0, err


def _new_shape_errors(name: str) -> dict:
    """{top faces on: (6, 3)} pixel errors of a box annotation's object points on the first frames of
    a new shape turned up to 90 degrees (seeds 3000-3005), with the top faces and without."""
    ann = _annotation(XarmLiftEnv(object="[cube,box]", object_yaw_range=45), 0)
    env = XarmLiftEnv(object=name, object_yaw_range=90)
    err = {True: [], False: []}
    for seed in range(3000, 3006):
        rgb, depth, k, gt = _reset(env, seed)
        for on in (True, False):
            pipe = KeypointPipeline(ann, PipelineSettings(top_faces=on))
            pipe.reset()
            err[on].append(np.linalg.norm(pipe(rgb, depth, k, env.world_from_camera).points_2d[:3] - gt[:3], axis=1))
    return {on: np.array(e) for on, e in err.items()}


@pytest.mark.parametrize("name", ["cylinder", "prism"])
def test_the_pipeline_maps_a_box_s_points_onto_a_new_shape_s_flat_top(name):
    """The box's template guesses a new shape's top centre a pixel or two off; the flat top measured
    from the depth puts it a quarter of a pixel off, and the corners on the top's edge where the
    shape's corner landmarks lie, within a pixel (the guess's own layout moved onto the measured centre,
    the rule before: the cylinder's centre 0.6 px, its corners 2.1 px off)."""
    err = _new_shape_errors(name)
    on, off = err[True][:, 0], err[False][:, 0]
    assert np.median(on) < 0.4 and np.median(off) > 2 * np.median(on), err
    assert np.median(err[True][:, 1:]) < 1.2, err


def test_a_box_s_corners_go_where_a_lying_capsule_s_straight_sides_end():
    """A capsule's corner landmarks lie where its straight part ends (lerobot_p3po/sims/xarm/objects.py):
    a box's corners placed at the stadium's straight sides land within 2 px of them, where the box's
    template puts them 2-8 px off."""
    err = _new_shape_errors("capsule")
    on, off = err[True], err[False]
    assert on.max() < 2.0 and np.median(off.max(1)) > 4.0, (on.round(1), off.round(1))


@pytest.mark.parametrize("dy", [-5, 5])
def test_a_guess_a_few_pixels_off_a_capsule_s_top_finds_it_around_the_guess(dy):
    """The guess's centre 5 px behind the capsule (the table: no face) or in front of its top (its
    rounded side, whose band at that height the top above "cuts"): the stadium is looked for around it."""
    ann = _annotation(XarmLiftEnv(object="[cube,box]", object_yaw_range=45), 0)
    coords = np.array(ann.top_face[:3])
    env = XarmLiftEnv(object="capsule", object_yaw_range=90)
    for seed in (3001, 3003):
        rgb, depth, k, gt = _reset(env, seed)
        guess = gt[:3] + [0.0, dy]
        at = top_face.measure(depth, k, guess[0])
        assert at is None or not at.stadium
        face, cam = top_face.place_group(depth, k, coords, guess, 9.5, world_from_camera=env.world_from_camera)
        assert face.stadium
        assert np.linalg.norm(geometry.project(cam, k) - gt[:3], axis=1).max() < 2.0


def test_a_guess_whose_corners_are_far_off_still_finds_the_capsule_s_top_near_its_centre():
    """A box's template on a capsule guessed a corner 16-20 px off where its centre was 5-9 px off (the
    axes lift's evaluation seeds 2002, 2003, 2021, 2023, 2027): the face is taken by the centre's shift."""
    ann = _annotation(XarmLiftEnv(object="[cube,box]", object_yaw_range=45), 0)
    coords = np.array(ann.top_face[:3])
    env = XarmLiftEnv(object="capsule", object_yaw_range=90)
    rgb, depth, k, gt = _reset(env, 3001)
    guess = gt[:3] + np.array([[0.0, -8.0], [2.0, -6.0], [14.0, -14.0]])  # the mean 10.9 px off: past 9.5
    face, cam = top_face.place_group(depth, k, coords, guess, 9.5, world_from_camera=env.world_from_camera)
    assert face.stadium and np.linalg.norm(geometry.project(cam, k) - gt[:3], axis=1).max() < 2.0


def test_the_settling_look_keeps_a_capsule_where_the_first_frame_put_it_on_its_top():
    """The three-size lift's annotation (seed 0's larger cube) with where propagate found its points
    start over its 30 demonstrations: on this capsule the template's centre lands 8 px off, the top
    face puts the points within 2 px. Frame 1's settling look finds the template where frame 0 found
    it: nothing jumped, nothing is restarted at the guess (a corner 19 px off when it was)."""
    ann = _annotation(XarmLiftEnv(object="[cube,box]", object_yaw_range=45, object_scales=[0.8, 1, 1.2]), 0)
    ann.starts = [[123.25, 131.81, 7.18], [111.37, 131.84, 8.03], [134.68, 132.06, 7.86],
                  [172.25, 155.22, 10.99], [160.33, 169.56, 11.51]]
    env = XarmLiftEnv(object="capsule", object_yaw_range=45, control_yaw=True)
    rgb, depth, k, gt = _reset(env, 2002)
    pipe = KeypointPipeline(ann, PipelineSettings())
    pipe.reset()
    errors = [np.linalg.norm(pipe(rgb, depth, k, env.world_from_camera).points_2d[:3] - gt[:3], axis=1)]
    guess = pipe._first_found[:3]  # the correspondence's frame-0 points, before the top face moved them
    assert np.linalg.norm(guess.mean(0) - gt[:3].mean(0)) > 6.5  # past SETTLE_JUMP (6.3 px here)
    rgb, depth, k, gt = _view(env, env.step(np.zeros(5, np.float32))[0])
    errors.append(np.linalg.norm(pipe(rgb, depth, k).points_2d[:3] - gt[:3], axis=1))
    assert np.max(errors) < 2.0, np.round(errors, 1)


def test_a_resting_object_s_points_keep_their_place_on_its_face_frame_after_frame():
    """Through the expert's approach to a turned cube, the points stay on the cube's measured face
    (3D within millimetres of the ground truth); without the faces the tracker's lifted points are
    off by several times as much."""
    from lerobot_p3po.sims.xarm.expert import run_expert_episode

    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45, control_yaw=True)
    ann = _annotation(env, 0)
    cols = [list(env.landmark_names).index(n) for n in POINTS[:3]]
    err = {}
    for on in (True, False):
        pipe = KeypointPipeline(ann, PipelineSettings(top_faces=on))
        pipe.reset()
        errors = []

        def step(obs, action, pipe=pipe, errors=errors):
            f = pipe(obs["pixels"], obs["depth"][..., 0], obs["camera_intrinsics"].reshape(3, 3))
            gt = obs["landmarks_3d"].reshape(-1, 3)[cols]
            if len(errors) < 40:  # the approach: the cube rests, the hand above it
                errors.append(np.linalg.norm(f.points_3d[:3] - gt, axis=1))

        run_expert_episode(env, seed=11, max_steps=40, on_step=step)
        err[on] = float(np.median(errors))
    assert err[True] < 0.003 and err[False] > 2 * err[True], err


def test_a_cube_the_gripper_covers_at_reset_takes_its_whole_face_once_uncovered():
    """Seed 1010's reset frame shows the cube half behind the gripper: its face, measured partly,
    passes for a disc and the points land ~4 px off. When the gripper moves away the whole square is
    measured (TopFace.uncovers) and the points, and the tracker, go to it."""
    from lerobot_p3po.sims.xarm.expert import run_expert_episode

    env = XarmLiftEnv()
    ann = _annotation(env, 0)
    cols = [list(env.landmark_names).index(n) for n in POINTS[:3]]
    pipe = KeypointPipeline(ann, PipelineSettings())
    pipe.reset()
    errors = []

    def step(obs, action):
        f = pipe(obs["pixels"], obs["depth"][..., 0], obs["camera_intrinsics"].reshape(3, 3))
        gt = obs["landmarks_px"].reshape(-1, 2)[cols]
        errors.append(np.linalg.norm(f.points_2d[:3] - gt, axis=1))

    run_expert_episode(env, seed=1010, max_steps=60, on_step=step)
    errors = np.array(errors)
    assert errors[0, 0] > 3.0  # the covered view: the centre guessed off
    assert np.median(errors[35:60]) < 0.5, errors[35:60]
    assert pipe._episode_face[0].rectangle  # the episode's face is the whole square from then on


@pytest.mark.parametrize("seed", [2013, 2024])
def test_a_cube_a_little_covered_at_reset_is_turned_by_its_cut_face(seed, monkeypatch):
    """On these reset frames the gripper covers a strip of a turned cube's top: the face fills too
    little of its rectangle for one (a disc's share), but the gripper's depth above its rim tells a
    cut square, whose sides give the turn. The corners land within 1.6 px (3-5 px off with the
    correspondence's layout, what a face that passes for a disc keeps)."""
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    ann = _annotation(XarmLiftEnv(), 0)
    rgb, depth, k, gt = _reset(env, seed)
    face = top_face.measure(depth, k, gt[0])
    assert env.shape.name == "cube" and face.cut and not face.rectangle
    err = {}
    for cut in (True, False):
        if not cut:  # no rim is that much above: no face is taken for a cut one
            monkeypatch.setattr(top_face, "CUT", 2.0)
        pipe = KeypointPipeline(ann, PipelineSettings())
        pipe.reset()
        err[cut] = np.linalg.norm(pipe(rgb, depth, k).points_2d[:3] - gt[:3], axis=1).max()
    assert err[True] < 1.6 and err[False] > 3.0, err


def test_a_cube_s_corners_are_named_after_the_world_s_axes_whichever_way_the_annotated_box_lay():
    """A square looks the same turned by 90 degrees: which corner is which is a convention. Named from
    the annotated box (turned 9.6 degrees), the correspondence's guess on a cube turned 30-43 degrees
    from the world's axes was nearer another quarter turn on these reset frames, 7-8 px off the sim's
    landmarks (named, as the expert grasps, the short way from the world's axes); with the camera's
    extrinsics on the annotated and the episode's frame the corners are named after the world's axes."""
    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    rgb, depth, k, gt = _reset(env, 0)  # the box
    world = env.world_from_camera
    ann = Annotation(points=gt.tolist(), labels=POINTS, image_size=list(rgb.shape[:2]), object_ids=[0, 0, 0, 1, 1],
                     landmarks=POINTS, image=rgb)
    faces = {named: top_face.face_coords(depth, k, ann.points_array, ann.image_size, ann.object_ids,
                                         world if named else None) for named in (True, False)}
    for seed in (5038, 5089):  # cubes the guess named another way (benchmarks/RESULTS.md, fortieth session)
        rgb, depth, k, gt = _reset(env, seed)
        assert env.shape.name == "cube" and 28 < np.degrees(env.object_yaw) < 45
        err = {}
        for named in (True, False):
            ann.top_face, ann.top_face_world = faces[named], named or None
            pipe = KeypointPipeline(ann, PipelineSettings())
            pipe.reset()
            err[named] = np.linalg.norm(pipe(rgb, depth, k, world).points_2d[:3] - gt[:3], axis=1).max()
        assert err[True] < 1.0 and err[False] > 5.0, (seed, err)


@pytest.mark.parametrize("seed", [6015, 6058])  # boxes turned -84.0 and -89.1 degrees
def test_a_box_turned_near_a_half_turn_keeps_its_world_named_corners_past_the_settling_frame(seed):
    """Named from the annotated box (turned +9.6 degrees), a box turned past -80 is nearer the other
    half turn (the corners 12 px off the landmarks); the guess, 15-17 px off, is still near enough for
    the measured face to be the guessed object, and the world's axes name its corners, on the first
    frame and after the next frame's settling look (which compares where the object is, not how its
    corners are named)."""
    from lerobot_p3po.sims.xarm.expert import run_expert_episode

    env = XarmLiftEnv(object="[cube,box]", object_yaw_range=45)
    rgb, depth, k, gt = _reset(env, 0)
    world = env.world_from_camera
    ann = Annotation(points=gt.tolist(), labels=POINTS, image_size=list(rgb.shape[:2]), object_ids=[0, 0, 0, 1, 1],
                     landmarks=POINTS, image=rgb, top_face_world=True)
    ann.top_face = top_face.face_coords(depth, k, ann.points_array, ann.image_size, ann.object_ids, world)
    env = XarmLiftEnv(object="box", object_yaw_range=90)
    cols = [list(env.landmark_names).index(n) for n in POINTS[:3]]
    err = {}
    for named in (True, False):
        ann.top_face_world = named or None
        pipe = KeypointPipeline(ann, PipelineSettings())
        pipe.reset()
        errors = []

        def step(obs, action, pipe=pipe, errors=errors):
            f = pipe(obs["pixels"], obs["depth"][..., 0], obs["camera_intrinsics"].reshape(3, 3), world)
            errors.append(np.linalg.norm(f.points_2d[:3] - obs["landmarks_px"].reshape(-1, 2)[cols], axis=1).max())

        run_expert_episode(env, seed=seed, max_steps=4, on_step=step)
        err[named] = errors
    assert max(err[True]) < 1.0 and min(err[False]) > 8.0, err
