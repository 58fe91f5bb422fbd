"""The xArm sim's object shapes, yaw and wrist-yaw action (issue 13): geometry, landmarks, expert, flags."""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import BIN, cli_in_process, run
from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES, XarmLiftEnv
from lerobot_p3po.sims.xarm.expert import run_expert_episode
from lerobot_p3po.sims.xarm.objects import SHAPES, make_shape
from lerobot_p3po.sims.xarm.scene import TABLE_TOP_Z

OBJECT_POINTS = slice(0, 5)  # object_top_center and the four top corners


@pytest.mark.parametrize("name", SHAPES)
def test_every_shape_rests_on_the_table_with_its_landmarks_on_its_surface(name):
    env = XarmLiftEnv(object=name, object_yaw_range=60)
    try:
        obs, _ = env.reset(seed=5)
        shape = env.shape
        assert shape.name == name
        # Settled on the table: its bottom at the table top (the reset lets it fall 0.4 s).
        assert abs(env.object_pos[2] - shape.half_height - TABLE_TOP_Z) < 0.003
        px = obs["landmarks_px"].reshape(-1, 2)[OBJECT_POINTS]
        z = obs["landmarks_3d"].reshape(-1, 3)[OBJECT_POINTS, 2]
        depth = obs["depth"][..., 0]
        u, v = np.round(px).astype(int).T
        # Each top landmark is a visible point of the rendered surface (the camera sees the top): the
        # depth within a pixel of its projection (a corner's own pixel may show the table behind).
        assert (obs["landmarks_visible"][OBJECT_POINTS] == 1).all()
        near = np.stack([depth[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
        assert np.abs(near - z).min(axis=0).max() < 0.015, (near, z)  # 1.5 cm: curved tops too
        # ... and the object's colour is under its top centre, not the table's grey.
        r, g, b = obs["pixels"][v[0], u[0]].astype(int)
        assert g > r + 20, (r, g, b)
    finally:
        env.close()


def test_shapes_differ_and_their_size_flags_apply():
    sizes = {n: make_shape(n) for n in SHAPES}
    assert len({(s.geom, s.size, s.half_height, s.grasp_half_width) for s in sizes.values()}) == len(SHAPES)
    box = make_shape("box", box_half_sizes=[0.06, 0.02, 0.03])
    assert (box.half_length, box.grasp_half_width, box.half_height) == (0.06, 0.02, 0.03)
    cyl = make_shape("cylinder", cylinder_radius=0.025, cylinder_half_height=0.05)
    assert (cyl.grasp_half_width, cyl.half_height) == (0.025, 0.05)
    # cube_half_size scales every shape that has no size flag of its own.
    for n in SHAPES:
        assert make_shape(n, 0.025).grasp_half_width < sizes[n].grasp_half_width
    # Every shape's frame puts its length on x and the fingers across the narrower side (y), as on the
    # box: the corners then say the same thing about the grasp axis on every shape.
    for n, s in sizes.items():
        assert s.grasp_half_width <= s.half_length, n


def test_an_object_list_draws_one_shape_per_episode_by_seed():
    env = XarmLiftEnv(object="[cube,box]", render_depth=False)
    try:
        drawn = []
        for seed in range(8):
            env.reset(seed=seed)
            drawn.append(env.shape.name)
        env.reset(seed=3)
        again = env.shape.name
    finally:
        env.close()
    assert set(drawn) == {"cube", "box"}
    assert again == drawn[3]


def test_object_scales_draw_several_sized_instances_that_the_expert_lifts():
    """`--env.object_scales`: each episode draws a size factor too; the sim's geometry and its landmarks
    follow the drawn size, a seed always gives the same instance, and the expert lifts the smallest."""
    env = XarmLiftEnv(object="[cube,box]", object_scales=[0.75, 1.1], render_depth=False)
    try:
        drawn = {}
        for seed in range(12):
            env.reset(seed=seed)
            top = env.landmarks_world()[LANDMARK_NAMES.index("object_top_center")]
            drawn[seed] = (env.shape.name, round(env.shape.half_height, 5))
            # The top centre landmark sits on the drawn instance's top (the table top + its height).
            assert top[2] - env.object_pos[2] == pytest.approx(env.shape.half_height, abs=2e-3)
        env.reset(seed=5)
        assert (env.shape.name, round(env.shape.half_height, 5)) == drawn[5]
        small = next(s for s, (n, h) in drawn.items() if n == "box" and h == round(0.75 * 0.8 * 0.035, 5))
        ok, _ = run_expert_episode(env, seed=small, max_steps=250)
        assert ok
    finally:
        env.close()
    heights = {h for _, h in drawn.values()}
    assert heights == {round(f * k * 0.035, 5) for f in (1.0, 0.8) for k in (0.75, 1.1)}


def test_yaw_range_turns_the_object_and_its_corners():
    env = XarmLiftEnv(object="box", object_yaw_range=90, render_depth=False)
    try:
        yaws = []
        for seed in range(10):
            env.reset(seed=seed)
            yaws.append(np.rad2deg(env.object_yaw))
            c, pp = env.landmarks_world()[[0, LANDMARK_NAMES.index("object_top_corner_pp")]]
            # The corner named pp is the box's corner nearest the +x+y quadrant as one sees it: in
            # the box's frame turned by 0 or 180 degrees (its symmetry), the one nearest the world's.
            turn = np.deg2rad(yaws[-1]) - env.grasp_yaw
            assert min(abs(turn), abs(abs(turn) - np.pi)) < 1e-3
            c_, s_ = np.cos(env.grasp_yaw), np.sin(env.grasp_yaw)
            np.testing.assert_allclose(pp[:2] - c[:2], np.array([[c_, -s_], [s_, c_]]) @ env.shape.top_points[1, :2],
                                       atol=1e-3)
    finally:
        env.close()
    yaws = np.array(yaws)
    assert (np.abs(yaws) <= 90.5).all() and np.ptp(yaws) > 60
    flat = XarmLiftEnv(object="box", render_depth=False)
    flat.reset(seed=0)
    assert abs(flat.object_yaw) < 0.01
    flat.close()


def test_control_yaw_adds_a_wrist_yaw_action_and_state():
    env = XarmLiftEnv(control_yaw=True, render_depth=False)
    try:
        obs, _ = env.reset(seed=0)
        assert env.action_space.shape == (5,) and obs["agent_pos"].shape == (5,)
        for _ in range(20):
            obs, *_ = env.step(np.array([0, 0, 0, -1, 1.0], np.float32))
        assert np.deg2rad(30) < obs["agent_pos"][4] == pytest.approx(env.wrist_yaw, abs=1e-6)
        with pytest.raises(ValueError, match="takes 5-D actions"):
            env.step(np.zeros(4, np.float32))
    finally:
        env.close()
    plain = XarmLiftEnv(render_depth=False)
    assert plain.action_space.shape == (4,)
    plain.close()


@pytest.mark.parametrize("name", SHAPES)
def test_expert_turns_to_the_grasp_axis_and_lifts_every_shape(name):
    env = XarmLiftEnv(object=name, object_yaw_range=90, control_yaw=True, render_depth=False)
    try:
        ok, _ = run_expert_episode(env, seed=2, max_steps=250)  # seed 2: a 41-degree yaw
        assert ok
        assert abs(np.rad2deg(env.wrist_yaw - env.grasp_yaw)) < 5
    finally:
        env.close()


@pytest.mark.parametrize(("flag", "message"), [
    ("--env.object=pyramid", "unknown object 'pyramid'"),
    ("--env.box_half_sizes=[0.05,-0.02,0.03]", "must be 3 positive numbers"),
    ("--env.cube_half_size=0.2", "impossible for the gripper"),
    ("--env.object_yaw_range=200", "object_yaw_range=200.0 degrees: use 0-180"),
    ("--env.object_scales=[1,-0.5]", "give positive size factors"),
    ("--env.object_scales=[1,1.5]", "--env.object_scales=1.5: cube: half width 0.053 m across the fingers"),
])
def test_bad_object_flags_are_one_line(tmp_path, capfd, flag, message):
    extra = ["--env.object=box"] if "box_half" in flag else []
    r = cli_in_process(capfd, ["record", "--env.type=xarm", *extra, flag, f"--dataset.root={tmp_path / 'x'}",
                               "--num_episodes=1"])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr[-2000:]
    assert not (tmp_path / "x").exists()


def test_record_with_a_shape_list_and_yaw_writes_5d_actions(tmp_path):
    root = tmp_path / "ds"
    r = run([BIN / "lerobot-p3po", "record", "--env.type=xarm", "--env.object=[cylinder,prism]",
             "--env.object_yaw_range=90", "--env.control_yaw=true", "--env.render_depth=false",
             "--dataset.repo_id=local/shapes", f"--dataset.root={root}", "--num_episodes=2", "--seed=4"])
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["action"]["shape"] == [5]
    assert info["features"]["action"]["names"][-1] == "dyaw"
    assert info["features"]["observation.state"]["shape"] == [5]
    assert info["total_episodes"] == 2


# ---- XarmPlace-v0 -------------------------------------------------------------------------------

def test_place_expert_puts_the_object_on_the_target_and_lets_go():
    from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

    env = XarmPlaceEnv(object="[box,prism]", object_yaw_range=90, control_yaw=True, num_distractors=2,
                       render_depth=False)
    try:
        ok, steps = run_expert_episode(env, seed=11, max_steps=400)
        assert ok and steps < 400
        assert np.linalg.norm(env.object_pos[:2] - env.target_pos[:2]) < env.target_radius
        assert not env.fingers_touch_object()
        # Holding on does not count: the same episode with the fingers kept closed never succeeds.
        env.reset(seed=11)
        from lerobot_p3po.sims.xarm.expert import expert_for

        expert = expert_for(env)
        for _ in range(400):
            a = expert()
            if expert.phase in ("release", "retreat"):
                a[3] = 1.0
            *_, term, _, info = env.step(a)
            assert not info["is_success"]
    finally:
        env.close()


def test_place_target_moves_with_the_seed_and_carries_its_landmarks():
    from lerobot_p3po.sims.xarm.place import PLACE_LANDMARK_NAMES, XarmPlaceEnv

    env = XarmPlaceEnv(target_rgba=[0.9, 0.1, 0.1, 1.0], target_radius=0.07)
    try:
        spots = []
        for seed in range(6):
            obs, _ = env.reset(seed=seed)
            spots.append(env.target_pos[:2])
            assert np.linalg.norm(env.target_pos[:2] - env.object_pos[:2]) > 0.07 + env.shape.footprint_radius
            px = obs["landmarks_px"].reshape(-1, 2)
            assert len(px) == len(PLACE_LANDMARK_NAMES) == len(obs["landmarks_visible"])
            u, v = np.round(px[PLACE_LANDMARK_NAMES.index("target_center")]).astype(int)
            r, g, b = obs["pixels"][v, u].astype(int)
            assert r > g + 60 and r > b + 60, (r, g, b)  # the red disc is under its centre landmark
    finally:
        env.close()
    assert np.ptp(np.array(spots), axis=0).max() > 0.05


def test_a_large_target_finds_room_beside_an_object_near_the_spawn_edge():
    # Radius 0.08 m: on seed 2002 no draw keeps the full 4 cm gap (lerobot-eval crashed there).
    from lerobot_p3po.sims.xarm.place import XarmPlaceEnv

    env = XarmPlaceEnv(target_radius=0.08, render_depth=False)
    try:
        env.reset(seed=2002)
        gap = np.linalg.norm(env.target_pos[:2] - env.object_pos[:2]) - 0.08 - env.shape.footprint_radius
        assert 0.0 < gap < 0.04, gap
        ok, _ = run_expert_episode(env, seed=2002, max_steps=400)
        assert ok
    finally:
        env.close()


@pytest.mark.parametrize(("flags", "message"), [
    (["--env.task=XarmPlace-v0", "--env.target_radius=0.01"], "target_radius=0.01 m: use"),
    (["--env.task=XarmPush-v0"], "unknown xArm task 'XarmPush-v0'"),
])
def test_bad_place_flags_are_one_line(tmp_path, capfd, flags, message):
    r = cli_in_process(capfd, ["record", "--env.type=xarm", *flags, f"--dataset.root={tmp_path / 'x'}",
                               "--num_episodes=1"])
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and message in lines[0], r.stderr[-2000:]


def test_lerobots_env_factory_builds_the_place_task_with_its_flags():
    """What lerobot-eval builds from --env.type=xarm --env.task=XarmPlace-v0 (LeRobot's own factory)."""
    from lerobot.envs.factory import make_env

    from lerobot_p3po.sims.xarm import XarmEnv
    from lerobot_p3po.sims.xarm.place import PLACE_LANDMARK_NAMES

    cfg = XarmEnv(task="XarmPlace-v0", target_radius=0.08, control_yaw=True, render_depth=False)
    assert cfg.episode_length == 400 and cfg.features["action"].shape == (5,)
    envs = make_env(cfg, n_envs=1)
    vec = next(iter(next(iter(envs.values())).values()))
    try:
        obs, _ = vec.reset(seed=[3])
        assert obs["landmarks_px"].shape == (1, 2 * len(PLACE_LANDMARK_NAMES))
        env = vec.envs[0].unwrapped
        assert env.task == "XarmPlace-v0" and env.target_radius == 0.08 and env.action_space.shape == (5,)
    finally:
        vec.close()
