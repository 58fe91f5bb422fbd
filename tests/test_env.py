"""The xArm lift sim: determinism, calibration, landmarks, variants, the expert, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_p3po import geometry
from lerobot_p3po.sims.xarm import LANDMARK_NAMES, XarmLiftEnv
from lerobot_p3po.sims.xarm.expert import run_expert_episode
from lerobot_p3po.sims.xarm.scene import TABLE_TOP_Z, SceneError


@pytest.fixture(scope="module")
def env():
    e = XarmLiftEnv()
    yield e
    e.close()


def _bilinear(img: np.ndarray, u: float, v: float) -> float:
    u0, v0 = int(np.floor(u)), int(np.floor(v))
    a, b = u - u0, v - v0
    p = img[v0 : v0 + 2, u0 : u0 + 2]
    return float(p[0, 0] * (1 - a) * (1 - b) + p[0, 1] * a * (1 - b) + p[1, 0] * (1 - a) * b + p[1, 1] * a * b)


def test_reset_and_step_are_deterministic(env):
    act = np.array([0.3, -0.2, 0.1, 1.0], np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=7)
        for _ in range(5):
            obs, *_ = env.step(act)
        runs.append(obs)
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=key)
    other, _ = env.reset(seed=8)
    assert not np.array_equal(other["landmarks_px"], runs[0]["landmarks_px"])


def test_render_shows_the_current_state(env):
    """render() reuses the observation's frame (lerobot-eval's video) but never a stale one."""
    import mujoco

    obs, _ = env.reset(seed=3)
    for _ in range(4):
        obs, *_ = env.step(np.array([0.5, 0.0, -0.5, 1.0], np.float32))
    np.testing.assert_array_equal(env.render(), obs["pixels"])
    np.testing.assert_array_equal(env.render(), env._render_rgb_depth(False)[0])
    env.data.qpos[0] += 0.3  # the state moved without a step: the frame must follow
    mujoco.mj_forward(env.model, env.data)
    moved = env.render()
    assert not np.array_equal(moved, obs["pixels"])
    np.testing.assert_array_equal(moved, env._render_rgb_depth(False)[0])


def test_one_pass_colour_and_depth_equal_mujocos_two_renders():
    """The observation reads colour and depth from one render pass (render.py); MuJoCo's Renderer
    draws twice (lit, then segment-coloured for depth). Over an expert episode of a cluttered scene,
    both cameras: the same colour, and the same depth once clipped at depth_far, bit for bit."""
    import mujoco

    e = XarmLiftEnv(num_distractors=2, cameras=["front", "side"])
    ref = mujoco.Renderer(e.model, e.height, e.width)
    step, compared = [0], [0]

    def compare(obs, action):
        step[0] += 1
        if step[0] % 10 != 1:  # every tenth frame: approach, grasp and lift are all in
            return
        compared[0] += 1
        for cam in e._cam_ids:
            ref.update_scene(e.data, camera=cam)
            rgb = ref.render()
            ref.enable_depth_rendering()
            depth = np.minimum(ref.render(), e.depth_far)
            ref.disable_depth_rendering()
            got_rgb, got_depth = e._render_rgb_depth(True, cam)
            np.testing.assert_array_equal(got_rgb, rgb)
            np.testing.assert_array_equal(got_depth[..., 0], depth)
            assert (depth < e.depth_far).mean() > 0.5  # the scene, not only background, is compared

    ok, steps = run_expert_episode(e, seed=3, max_steps=300, on_step=compare)
    ref.close()
    e.close()
    assert ok and compared[0] >= 5


def test_landmark_depth_matches_rendered_depth(env):
    """A visible landmark on the cube's top face lies on the rendered surface.

    Tolerance 3 mm: bilinear depth at the exact sub-pixel projection of a point on a planar face
    is exact up to the depth buffer's precision and the interpolation across one pixel of a
    plane seen at an angle (< 1 mm here); 3 mm leaves room and is still far below any occluder."""
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        cam = env.landmarks_camera()
        px = obs["landmarks_px"].reshape(-1, 2)
        i = LANDMARK_NAMES.index("object_top_center")
        assert obs["landmarks_visible"][i] == 1.0
        d = _bilinear(obs["depth"][..., 0], *px[i])
        assert abs(d - cam[i, 2]) < 0.003, (seed, d, cam[i, 2])


def test_fingertips_are_visible_surface_points_that_follow_the_fingers(env):
    """Fingertip landmarks lie on the finger's rendered surface (visible at reset, their depth that
    of the render) and move with the finger: closing the gripper brings them together, and
    landmarks_3d is landmarks_camera()."""
    obs, _ = env.reset(seed=0)
    tips = [LANDMARK_NAMES.index("left_fingertip"), LANDMARK_NAMES.index("right_fingertip")]
    px = obs["landmarks_px"].reshape(-1, 2)
    cam = obs["landmarks_3d"].reshape(-1, 3)
    np.testing.assert_allclose(cam, env.landmarks_camera(), atol=1e-5)
    for i in tips:
        assert obs["landmarks_visible"][i] == 1.0, LANDMARK_NAMES[i]
        u, v = np.round(px[i]).astype(int)
        window = obs["depth"][v - 1 : v + 2, u - 1 : u + 2, 0]
        assert np.abs(window - cam[i, 2]).min() < 0.01, (LANDMARK_NAMES[i], window, cam[i, 2])
    gap_open = np.linalg.norm(cam[tips[0]] - cam[tips[1]])
    for _ in range(30):
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, 1.0], np.float32))  # close, stay in place
    cam = obs["landmarks_3d"].reshape(-1, 3)
    assert np.linalg.norm(cam[tips[0]] - cam[tips[1]]) < gap_open - 0.005


def test_intrinsics_and_extrinsics_match_rendered_geometry(env):
    """Back-projecting the rendered depth of table pixels with K and world_from_camera lands on
    the table's top plane, and projecting the cube's centre lands on the cube's pixels."""
    obs, _ = env.reset(seed=0)
    k = obs["camera_intrinsics"].reshape(3, 3).astype(np.float64)
    t = obs["camera_extrinsics"].reshape(4, 4).astype(np.float64)
    depth = obs["depth"][..., 0]
    h, w = depth.shape
    vs, us = np.mgrid[165:200:3, 30:130:3]  # a patch of the table top in front of the cube
    pix = np.stack([us.ravel(), vs.ravel()], 1).astype(np.float64)
    world = geometry.camera_to_world(geometry.unproject(pix, depth[vs.ravel(), us.ravel()], k), t)
    on_table = np.abs(world[:, 2] - TABLE_TOP_Z) < 0.005
    assert on_table.mean() > 0.9, on_table.mean()
    centre_px = geometry.project(geometry.world_to_camera(env.object_pos[None], t), k)[0]
    u, v = np.round(centre_px).astype(int)
    cube_colour = np.array(env.opts.cube_rgba[:3]) * 255
    # Flat shading scales the colour; compare chromaticity of the pixel with the material's.
    pixel = obs["pixels"][v, u].astype(float)
    assert np.allclose(pixel / pixel.sum(), cube_colour / cube_colour.sum(), atol=0.06)


def test_variant_flags_change_the_render():
    base = XarmLiftEnv(render_depth=False)
    ref, _ = base.reset(seed=3)
    base.close()
    i = LANDMARK_NAMES.index("object_top_center")
    u, v = np.round(ref["landmarks_px"].reshape(-1, 2)[i]).astype(int)

    purple = XarmLiftEnv(render_depth=False, cube_rgba=[0.6, 0.2, 0.7, 1.0])
    obs, _ = purple.reset(seed=3)
    purple.close()
    np.testing.assert_allclose(obs["landmarks_px"], ref["landmarks_px"], atol=1e-3)  # same scene...
    assert np.abs(obs["pixels"][v, u].astype(int) - ref["pixels"][v, u].astype(int)).sum() > 60  # ...new colour

    small = XarmLiftEnv(render_depth=False, cube_half_size=0.02)
    obs, _ = small.reset(seed=3)
    small.close()
    spread = lambda o: np.ptp(o["landmarks_px"].reshape(-1, 2)[1:5], axis=0).max()  # noqa: E731
    assert spread(obs) < 0.75 * spread(ref)

    clutter = XarmLiftEnv(render_depth=False, num_distractors=2)
    obs, _ = clutter.reset(seed=3)
    d0 = clutter.data.geom_xpos[clutter.model.geom("distractor0_geom").id]
    d1 = clutter.data.geom_xpos[clutter.model.geom("distractor1_geom").id]
    clutter.close()
    assert (obs["pixels"] != ref["pixels"]).any(axis=-1).sum() > 200
    for d in (d0, d1):  # on the table, apart from the cube
        assert abs(d[2] - TABLE_TOP_Z - clutter.opts.distractor_half_size) < 0.005
        assert np.linalg.norm(d[:2] - clutter.object_pos[:2]) > 0.06

    wide = XarmLiftEnv(render_depth=False, cube_xy_range=0.10)
    spawn = []
    for s in range(12):
        wide.reset(seed=s)
        spawn.append(wide.object_pos[:2])
    wide.close()
    assert np.ptp(np.array(spawn), axis=0).max() > 0.1  # beyond the default +-5 cm square


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scripted_expert_succeeds(seed):
    env = XarmLiftEnv(render_depth=False)
    ok, steps = run_expert_episode(env, seed, max_steps=250)
    env.close()
    assert ok and steps < 250


def test_success_requires_lifting(env):
    env.reset(seed=0)
    for _ in range(10):
        _, _, terminated, _, info = env.step(np.zeros(4, np.float32))
    assert not terminated and not info["is_success"]


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"cube_half_size": 0.2}, "impossible"),
        ({"cube_rgba": [1.0, 0.0]}, "4 numbers"),
        ({"num_distractors": 7}, "distractor_rgba"),
        ({"cube_xy_range": 0.5}, "reach"),
        ({"observation_height": 8}, "impossible"),
    ],
)
def test_bad_variants_are_refused(kwargs, match):
    with pytest.raises(SceneError, match=match):
        XarmLiftEnv(**kwargs)


def test_too_many_distractors_to_place():
    rgba = [[0.9, 0.04 * i, 0.1, 1.0] for i in range(20)]  # 20 cubes cannot lie apart within reach
    env = XarmLiftEnv(render_depth=False, num_distractors=20, distractor_rgba=rgba)
    with pytest.raises(SceneError, match="use fewer"):
        env.reset(seed=0)
    env.close()


def test_calibration_is_valid_before_the_first_reset():
    """The recorder reads the calibration when it creates the dataset, before any reset."""
    fresh = XarmLiftEnv(render_depth=False)
    before = fresh.world_from_camera
    fresh.reset(seed=0)
    np.testing.assert_allclose(before, fresh.world_from_camera, atol=1e-9)  # the camera is fixed
    assert np.isclose(abs(np.linalg.det(before[:3, :3])), 1.0)
    fresh.close()


def test_second_camera(env):
    """--env.cameras='[front,side]': `pixels` becomes a dict (LeRobot's observation.images.<name>), each
    camera with its own depth, calibration and landmarks; the front view is the one-camera env's, the
    side camera's calibration back-projects its depth onto the table and its landmarks onto its depth."""
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    from lerobot_p3po.sims.xarm import XarmEnv

    two = XarmLiftEnv(cameras=["front", "side"])
    try:
        obs, _ = two.reset(seed=0)
        one, _ = env.reset(seed=0)
        assert set(obs["pixels"]) == {"front", "side"} and two.observation_space.contains(obs)
        np.testing.assert_array_equal(obs["pixels"]["front"], one["pixels"])
        np.testing.assert_array_equal(obs["landmarks_px.front"], one["landmarks_px"])
        k = obs["camera_intrinsics.side"].reshape(3, 3).astype(np.float64)
        t = obs["camera_extrinsics.side"].reshape(4, 4).astype(np.float64)
        depth = obs["images.side_depth"][..., 0]
        vs, us = np.mgrid[190:220:3, 20:200:6]  # the table top in the side view's foreground
        world = geometry.camera_to_world(geometry.unproject(np.stack([us.ravel(), vs.ravel()], 1).astype(float),
                                                            depth[vs.ravel(), us.ravel()], k), t)
        assert (np.abs(world[:, 2] - TABLE_TOP_Z) < 0.005).mean() > 0.9
        i = LANDMARK_NAMES.index("object_top_center")
        px = obs["landmarks_px.side"].reshape(-1, 2)[i]
        assert obs["landmarks_visible.side"][i] == 1.0
        assert abs(_bilinear(depth, *px) - obs["landmarks_3d.side"].reshape(-1, 3)[i, 2]) < 0.003
        batch = preprocess_observation({key: v if key == "pixels" else v[None] for key, v in obs.items()} | {
            "pixels": {c: img[None] for c, img in obs["pixels"].items()}})
        assert {"observation.images.front", "observation.images.side", "observation.images.side_depth",
                "observation.camera_intrinsics.side"} <= set(batch)
    finally:
        two.close()
    feats = env_to_policy_features(XarmEnv(cameras=["front", "side"]))
    assert feats["observation.images.side"].shape == (3, 224, 224) and "observation.image" not in feats
    assert "observation.image" in env_to_policy_features(XarmEnv())
    with pytest.raises(Exception, match="name each camera once, from front, side"):
        XarmEnv(cameras=["front", "top"])


def test_depth_as_a_second_camera(env):
    """--env.depth_image=true (the RGB-D image baseline): `pixels` holds the one-camera env's RGB and
    its depth as a 3-channel grey image, linear over DEPTH_IMAGE_RANGE_M, so LeRobot makes them
    observation.images.front and observation.images.depth."""
    from lerobot.envs.utils import env_to_policy_features

    from lerobot_p3po.sims.xarm import XarmEnv
    from lerobot_p3po.sims.xarm.env import DEPTH_IMAGE_RANGE_M, depth_image

    rgbd = XarmLiftEnv(depth_image=True)
    try:
        obs, _ = rgbd.reset(seed=0)
        one, _ = env.reset(seed=0)
        assert list(obs["pixels"]) == ["front", "depth"] and rgbd.observation_space.contains(obs)
        np.testing.assert_array_equal(obs["pixels"]["front"], one["pixels"])
        img = obs["pixels"]["depth"]
        assert img.dtype == np.uint8 and (img == img[..., :1]).all()
        near, far = DEPTH_IMAGE_RANGE_M
        d = one["depth"][..., 0]
        inside = (d > near + 0.01) & (d < far - 0.01)
        assert inside.mean() > 0.3  # the table and the arm are in range, not a blank image
        np.testing.assert_allclose(img[..., 0][inside] / 255.0 * (far - near) + near, d[inside], atol=0.003)
        assert (img[d >= far] == 255).all() and (img[d <= near] == 0).all()
    finally:
        rgbd.close()
    assert depth_image(np.full((2, 3, 1), 1.0, np.float32)).shape == (2, 3, 3)
    feats = env_to_policy_features(XarmEnv(depth_image=True))
    assert feats["observation.images.depth"].shape == (3, 224, 224) and "observation.images.front" in feats
    with pytest.raises(Exception, match="use one --env.cameras"):
        XarmEnv(depth_image=True, cameras=["front", "side"])
    with pytest.raises(SceneError, match="use one camera"):
        XarmLiftEnv(depth_image=True, cameras=["front", "side"])
