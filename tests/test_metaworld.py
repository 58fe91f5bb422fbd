"""LeRobot's own MetaWorld (`--env.type=metaworld`) installs and runs beside the xArm sim on the
project's MuJoCo (pyproject pins mujoco < 3.17: metaworld 3.0.0 breaks on newer builds), and
MetaWorld's scripted experts, which the recorder will use, solve it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

pytest.importorskip("metaworld", reason="the [metaworld] extra (make test installs it)")


def test_mujoco_is_one_both_sims_run_on():
    major, minor = (int(x) for x in mujoco.__version__.split(".")[:2])
    assert (3, 3) <= (major, minor) < (3, 17), mujoco.__version__


def test_lerobots_stock_metaworld_env_builds_and_steps():
    from lerobot.envs.configs import MetaworldEnv
    from lerobot.envs.factory import make_env

    envs = make_env(MetaworldEnv(task="metaworld-pick-place-v3"), n_envs=1)
    vec = envs["metaworld-pick-place-v3"][0]
    try:
        obs, _ = vec.reset(seed=[0])
        assert obs["pixels"].shape == (1, 480, 480, 3) and obs["agent_pos"].shape == (1, 4)
        first = obs["pixels"].copy()
        obs, *_ = vec.step(np.zeros((1, 4), np.float32))
        assert obs["pixels"].shape == first.shape
        again, _ = vec.reset(seed=[0])  # seeded resets are reproducible (the recorder relies on it)
        np.testing.assert_array_equal(again["pixels"], first)
    finally:
        vec.close()


@pytest.mark.parametrize("task", ["pick-place-v3", "drawer-open-v3", "button-press-topdown-v3"])
def test_metaworlds_scripted_expert_solves_the_task(task):
    """Through LeRobot's own wrapper (its object positions follow the seed), on the raw MetaWorld
    observation the wrapper drops: the expert's input."""
    from lerobot.envs.metaworld import TASK_POLICY_MAPPING, MetaworldEnv

    wrapper = MetaworldEnv(task=task)
    wrapper.reset(seed=1)
    raw_env = wrapper._env
    expert = TASK_POLICY_MAPPING[task]()
    raw, _ = raw_env.reset(seed=1)
    for _ in range(500):
        raw, _, _, _, info = raw_env.step(np.clip(expert.get_action(raw), -1, 1))
        if info.get("success"):
            break
    assert info.get("success"), f"{task}: the expert did not succeed in 500 steps"
