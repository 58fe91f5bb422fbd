"""The p3po policy: model properties, deployment, checkpoints, and the real lerobot-train / lerobot-eval."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_policy, make_pre_post_processors
from lerobot.utils.constants import OBS_STATE
from lerobot_p3po.policies.p3po.configuration_p3po import OBS_KEYPOINTS, P3POConfig
from lerobot_p3po.policies.p3po.modeling_p3po import (
    Linear,
    P3POPolicy,
    TemporalEnsembler,
    annotated_cameras,
    fit_state_view,
    shift_scene,
)
from lerobot_p3po.policies.p3po.processor_p3po import make_p3po_pre_post_processors

import lerobot_policy_p3po  # noqa: F401  (registers p3po and xarm, as LeRobot's plugin discovery does)
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.errors import P3POError
from lerobot_p3po.pipeline import PipelineSettings

from helpers import A, BIN, K, LANDMARKS, landmark_annotation, make_keypoint_dataset, run, run_ok

LABELS = [f"p{i}" for i in range(K)]  # the point names of the minimal annotation dicts below


def small_config(**kw) -> P3POConfig:
    base = {
        "device": "cpu",
        "dim_model": 32,
        "n_heads": 2,
        "n_layers": 2,
        "encoder_hidden_dim": 32,
        "head_hidden_dim": 32,
        "n_obs_steps": 4,
        "chunk_size": 3,
        "history_stride": 1,
        "use_state": False,  # the points only (the paper's policy); tests of the state say so
        "input_features": {
            OBS_KEYPOINTS: PolicyFeature(FeatureType.STATE, (K * 3,)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        },
        "output_features": {"action": PolicyFeature(FeatureType.ACTION, (A,))},
    }
    return P3POConfig(**{**base, **kw})


def batch_for(cfg: P3POConfig, b: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t, n = cfg.n_obs_steps, cfg.n_obs_steps + cfg.chunk_size - 1
    return {
        OBS_KEYPOINTS: torch.randn(b, t, K * 3, generator=g),
        "observation.state": torch.randn(b, t, 4, generator=g),
        "action": torch.randn(b, n, A, generator=g),
        "action_is_pad": torch.zeros(b, n, dtype=torch.bool),
    }


# ---- the model ---------------------------------------------------------------------------------
def test_registered_and_found_by_lerobot():
    assert get_policy_class("p3po") is P3POPolicy
    cfg = small_config()
    assert cfg.type == "p3po"
    # LeRobot hands one row per sample; the policy reads its history itself (test_training_data.py).
    assert cfg.observation_delta_indices is None and cfg.action_delta_indices is None
    assert cfg.observation_offsets == [-3, -2, -1, 0]
    assert cfg.action_offsets == [-3, -2, -1, 0, 1, 2]
    # The state is read where the inputs hold one (use_state=None, resolved and saved), or as told.
    auto = small_config(use_state=None)
    assert P3POConfig().use_state is None and P3POPolicy(auto).config.use_state is True
    with_state = P3POPolicy(small_config(use_state=True))
    assert with_state.point_features(torch.zeros(2, K * 3), torch.zeros(2, 4)).shape == (2, K * 3 + 4)
    points_only = P3POPolicy(small_config(use_state=False))
    assert "observation.state" not in points_only.config.input_features
    assert points_only.point_features(torch.zeros(2, K * 3)).shape == (2, K * 3)
    no_state = small_config(use_state=None, input_features={OBS_KEYPOINTS: PolicyFeature(FeatureType.STATE, (K * 3,))})
    assert P3POPolicy(no_state).config.use_state is False


def test_causal_masking():
    torch.manual_seed(0)
    policy = P3POPolicy(small_config()).eval()
    x = torch.randn(2, 4, K * 3)
    y = x.clone()
    y[:, 2] += 5.0  # change a later observation
    out_x, out_y = policy.model(policy.point_features(x)), policy.model(policy.point_features(y))
    assert torch.allclose(out_x[:, :2], out_y[:, :2], atol=1e-6)
    assert not torch.allclose(out_x[:, 2:], out_y[:, 2:])
    assert out_x.shape == (2, 4, 3, A)  # a chunk at every history position


def test_loss_masks_padding_and_predicts_every_position():
    torch.manual_seed(0)
    policy = P3POPolicy(small_config()).eval()
    batch = batch_for(policy.config)
    batch["action_is_pad"][:, -2:] = True
    loss, _ = policy.forward(batch)
    pred = policy.model(policy.point_features(batch[OBS_KEYPOINTS]))
    # Hand-made targets: position i, chunk slot j is action i + j; padded actions do not count.
    err, n = 0.0, 0
    for i in range(4):
        for j in range(3):
            if i + j < 4:
                err += ((pred[:, i, j] - batch["action"][:, i + j]) ** 2).mean(-1).sum()
                n += 2
    assert torch.allclose(loss, err / n, atol=1e-6)
    # Changing a padded action changes nothing; changing a valid one changes the loss.
    batch["action"][:, -1] += 100.0
    assert torch.allclose(policy.forward(batch)[0], loss)
    batch["action"][:, 0] += 1.0
    assert not torch.allclose(policy.forward(batch)[0], loss)
    # History positions that are copies from before the episode's start have no targets either.
    batch["observation.keypoints_is_pad"] = torch.tensor([[True, False, False, False]] * 2)
    batch["action"][:, 0] += 100.0  # only position 0 reads action 0
    loss_pad = policy.forward(batch)[0]
    batch["action"][:, 0] -= 100.0
    assert torch.allclose(policy.forward(batch)[0], loss_pad)


def keypoints_read(policy: P3POPolicy, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The keypoints the policy's encoder reads from `batch` in a training step and in evaluation."""
    seen, features = [], policy.point_features

    def spy(kp, state=None):
        seen.append(kp)
        return features(kp, state)

    policy.point_features = spy
    for mode in (True, False):
        policy.train(mode)
        policy.forward(batch)
    return seen[0], seen[1]


def test_keypoint_noise_is_a_persistent_training_offset():
    torch.manual_seed(0)
    policy = P3POPolicy(small_config(keypoint_noise_m=0.01))
    batch = batch_for(policy.config, b=8)
    training, evaluation = keypoints_read(policy, batch)
    d = training - batch[OBS_KEYPOINTS]
    assert torch.allclose(d, d[:, :1].expand_as(d), atol=1e-6)  # the same offset over the whole history
    assert 0.007 < d[:, 0].std() < 0.013, d[:, 0].std()
    assert torch.equal(evaluation, batch[OBS_KEYPOINTS])  # evaluation sees the keypoints as they are
    with pytest.raises(P3POError, match="keypoint_noise_m"):
        small_config(keypoint_noise_m=-1.0)


def test_object_scale_jitter_spreads_each_handled_object_about_its_mean():
    """Training only: an object on a measured top face (points 0-2) is spread about its mean by one factor
    per sample, over the whole history; the hand's point (3, no top face) is left as it is."""
    torch.manual_seed(0)
    ann = {"points": [[0, 0]] * K, "labels": LABELS, "image_size": [64, 64], "object_ids": [0, 0, 0, 1],
           "top_face": [[0, 0, 1], [1, 1, 1], [-1, -1, 1], None]}
    policy = P3POPolicy(small_config(object_scale_jitter=0.4, annotation=ann))
    batch = batch_for(policy.config, b=16)
    training, evaluation = keypoints_read(policy, batch)
    before, after = (x.unflatten(-1, (-1, 3)) for x in (batch[OBS_KEYPOINTS], training))
    assert torch.equal(after[:, :, 3:], before[:, :, 3:])
    assert torch.allclose(after[:, :, :3].mean(2), before[:, :, :3].mean(2), atol=1e-5)
    mean = before[:, :, :3].mean(2, keepdim=True)
    x, y = (before[:, :, :3] - mean).flatten(1), (after[:, :, :3] - mean).flatten(1)  # (B, T*3*3)
    f = (x * y).sum(1, keepdim=True) / (x * x).sum(1, keepdim=True)  # each sample's factor (least squares)
    assert torch.allclose(y, f * x, atol=1e-5)  # one factor a sample, over its whole history
    assert 0.6 <= f.min() and f.max() <= 1.4 and f.std() > 0.1
    assert torch.equal(evaluation, batch[OBS_KEYPOINTS])
    with pytest.raises(P3POError, match="top faces"):
        P3POPolicy(small_config(object_scale_jitter=0.4, annotation={**ann, "object_ids": [0, 0, 1, 1],
                                                                     "top_face": [None] * K}))
    with pytest.raises(P3POError, match="object_scale_jitter"):
        small_config(object_scale_jitter=1.5)
    # Several cameras: an object seen by two is two groups, one a camera (each camera's points lie in its
    # own frame, and its own pipeline tracks them), though the annotation gives it one id.
    two = {"points": [[0, 0]] * K, "labels": LABELS, "image_size": [64, 64], "object_ids": [0, 0, 0, 0],
           "cameras": ["observation.images.front"] * 2 + ["observation.images.side"] * 2,
           "camera": "observation.images.front", "image_sizes": {"observation.images.side": [48, 48]}}
    found = annotated_cameras(small_config(annotation=two))
    assert list(found) == ["observation.images.front", "observation.images.side"]
    assert [g.tolist() for gs in found.values() for g in gs] == [[0, 1], [2, 3]]
    world = small_config(annotation=two, pipeline={"frame": "world"})  # the points of both in one frame
    assert list(annotated_cameras(world, frames=True)) == [""] and len(annotated_cameras(world)) == 2
    assert len(annotated_cameras(small_config(annotation=two), frames=True)) == 2


def test_scene_shift_moves_every_point_as_the_camera_sees_the_hand_move(tmp_path):
    """Training only: the hand's points follow the state through a camera rotation; the fit finds that
    view, and the shift moves every point by the view of one offset per sample and the state's x, y by it."""
    rng = np.random.default_rng(0)
    c, s = math.cos(0.6), math.sin(0.6)
    rotation = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    position = rng.uniform(-0.1, 0.1, (500, 3))
    hand = position @ rotation.T + [0.1, 0.0, 0.8]  # the hand's two points straddle its place
    kp = np.concatenate([rng.normal(0.5, 0.1, (500, 6)), hand - [0.02, 0, 0], hand + [0.02, 0, 0]], axis=1)
    groups = [np.array([0, 1]), np.array([2, 3])]
    view = fit_state_view(kp, position, {"front": groups})
    assert view.shape == (4, 2, 3)
    for k in range(4):  # rows: the camera's view of the state's x, y, for every point of the camera
        np.testing.assert_allclose(view[k], rotation.T[:2], atol=1e-9)
    with pytest.raises(P3POError, match="follows the state"):
        fit_state_view(kp, position, {"front": [np.array([0, 1])]})  # the hand not annotated
    # A second camera (its points in its own frame, turned by another rotation) gets its own view.
    side = np.array([[0, 1, 0], [0, 0, -1], [-1, 0, 0]], float)
    hand_side = position @ side.T + [0, 0, 1.2]
    kp2 = np.concatenate([kp, rng.normal(0.5, 0.1, (500, 3)), hand_side], axis=1)
    two = fit_state_view(kp2, position, {"front": groups, "side": [np.array([4]), np.array([5])]})
    np.testing.assert_allclose(two[:4], view, atol=1e-9)
    np.testing.assert_allclose(two[4], side.T[:2], atol=1e-9)  # the side camera's table point: the side's view
    with pytest.raises(P3POError, match="on side follows the state"):
        fit_state_view(kp2, position, {"front": groups, "side": [np.array([4])]})  # no hand on the side camera

    torch.manual_seed(0)
    batch = batch_for(small_config(), b=64)
    shifted, state = shift_scene(batch[OBS_KEYPOINTS], batch["observation.state"],
                                 torch.as_tensor(view, dtype=torch.float32), [0, 1], 0.03)
    d = state - batch["observation.state"]
    assert torch.equal(d[..., 2:], torch.zeros_like(d[..., 2:]))  # the height and the gripper stay
    assert torch.allclose(d, d[:, :1].expand_as(d), atol=1e-6)  # one offset a sample, over its history
    assert d.abs().max() <= 0.03 + 1e-6 and d[:, 0, :2].std() > 0.01
    moved = (shifted - batch[OBS_KEYPOINTS]).unflatten(-1, (-1, 3))  # (B, T, K, 3)
    expect = (d[..., :2] @ torch.as_tensor(view[0], dtype=torch.float32))[:, :, None].expand_as(moved)
    assert torch.allclose(moved, expect, atol=1e-6)  # every point by the same camera-frame offset
    kp6, state6 = torch.randn(64, 3, 6 * 3), torch.randn(64, 3, 4)  # two cameras' six points
    shifted, state = shift_scene(kp6, state6, torch.as_tensor(two, dtype=torch.float32), [0, 1], 0.03)
    moved = (shifted - kp6).unflatten(-1, (-1, 3))
    d = (state - state6)[..., :2]
    for k, cam in ((0, view[0]), (3, view[0]), (4, side.T[:2]), (5, side.T[:2])):  # each point by its camera's view
        assert torch.allclose(moved[:, :, k], d @ torch.as_tensor(cam, dtype=torch.float32), atol=1e-6)

    # Through the policy: the fit runs on the training frames, and refuses data where nothing follows the
    # state when the shift is asked for; the default (None) then trains without it, and says so in its config.
    ann = landmark_annotation()
    ds = make_keypoint_dataset(tmp_path / "kp", ann)  # random state: no point follows it
    small = {"device": "cpu", "dim_model": 32, "n_heads": 2, "n_layers": 1}
    with pytest.raises(P3POError, match="follows the state"):
        make_policy(P3POConfig(**small, scene_shift_m=0.03), ds_meta=ds.meta)
    with pytest.raises(P3POError, match=r"\.x and <name>\.y"):
        make_policy(P3POConfig(**small, scene_shift_m=0.03, use_state=False), ds_meta=ds.meta)
    assert make_policy(P3POConfig(**small), ds_meta=ds.meta).config.scene_shift_m == 0.0
    with pytest.raises(P3POError, match="scene_shift_m"):
        small_config(scene_shift_m=-0.01)


def test_2d_points_are_read_as_two_values():
    """A --depth=none dataset's points (u, v, 0): the encoder reads K*2 values, z never matters, the
    graph holds pixel distances, the noise is in pixels and stays off z; the wrong unit is refused."""
    feats = {OBS_KEYPOINTS: {"dtype": "float32", "shape": [K * 3], "info": {
        "p3po_pipeline": dataclasses.asdict(PipelineSettings(depth="none"))}}, "observation.state": {"shape": [4]}}
    for representation, width in (("points", K * 2), ("graph", K * (K - 1) // 2)):
        cfg = small_config(representation=representation)
        cfg.set_dataset_feature_metadata(feats)
        assert cfg.point_dim == 2
        policy = P3POPolicy(cfg).eval()
        assert policy.model.encoder[0].in_features == width
        kp = torch.randn(3, K * 3) * 50
        moved = kp.clone()
        moved[:, 2::3] += 7.0  # z is not an input
        assert torch.equal(policy.point_features(kp), policy.point_features(moved))
    cfg = small_config(keypoint_noise_px=2.0)
    cfg.set_dataset_feature_metadata(feats)
    policy = P3POPolicy(cfg).train()
    seen, features = [], policy.point_features
    policy.point_features = lambda kp, state=None: seen.append(kp) or features(kp, state)
    batch = batch_for(policy.config, b=8)
    policy.forward(batch)
    d = (seen[-1] - batch[OBS_KEYPOINTS])[:, 0]
    assert not d[:, 2::3].any() and 1.4 < d[:, 0::3].std() < 2.6
    with pytest.raises(P3POError, match="keypoints are pixels .*keypoint_noise_px"):
        bad = small_config(keypoint_noise_m=0.01)
        bad.set_dataset_feature_metadata(feats)
        P3POPolicy(bad)
    with pytest.raises(P3POError, match="keypoints are 3D .*keypoint_noise_m"):
        P3POPolicy(small_config(keypoint_noise_px=1.0))
    three_d = small_config()
    three_d.set_dataset_feature_metadata({OBS_KEYPOINTS: {"dtype": "float32", "shape": [K * 3]}})
    with pytest.raises(P3POError, match="reads 3 values per keypoint but the dataset's keypoints have 2"):
        three_d.set_dataset_feature_metadata(feats)
    assert small_config().coords == 3  # a checkpoint from before point_dim: 3D


def test_history_stride_targets_and_deployment():
    """history_stride=2: history positions are 2 frames apart in the history read, the targets
    and the deployed history alike."""
    torch.manual_seed(0)
    cfg = small_config(history_stride=2)
    assert cfg.observation_offsets == [-6, -4, -2, 0]
    assert cfg.action_offsets == list(range(-6, 3))  # every frame from the oldest to newest + chunk
    policy = P3POPolicy(cfg).eval()
    g = torch.Generator().manual_seed(1)
    batch = {OBS_KEYPOINTS: torch.randn(2, 4, K * 3, generator=g), "action": torch.randn(2, 9, A, generator=g),
             "action_is_pad": torch.zeros(2, 9, dtype=torch.bool)}
    loss, _ = policy.forward(batch)
    pred = policy.model(policy.point_features(batch[OBS_KEYPOINTS]))
    want = torch.stack([((pred[:, i, j] - batch["action"][:, 2 * i + j]) ** 2).mean(-1)
                        for i in range(4) for j in range(3)]).mean()
    assert torch.allclose(loss, want, atol=1e-6)
    # Deployed frame by frame, the history is every other frame, the first one repeated back in time.
    frames = [torch.randn(1, K * 3, generator=g) for _ in range(5)]
    chunks = [policy.predict_action_chunk({OBS_KEYPOINTS: f}) for f in frames]
    padded = [frames[0]] * 6 + frames  # frames[-7:] spans the history at the last step
    hist = torch.stack(padded[-7::2], 1)
    assert torch.allclose(chunks[-1], policy.model(policy.point_features(hist))[:, -1], atol=1e-6)


def test_deployment_ignores_autocast():
    """lerobot-eval wraps the rollout in autocast when --policy.use_amp (a training speed-up): the
    deployed model still runs in full precision, with the same actions."""
    torch.manual_seed(0)
    policy = P3POPolicy(small_config()).eval()
    g = torch.Generator().manual_seed(2)
    frames = [{OBS_KEYPOINTS: torch.randn(1, K * 3, generator=g), "observation.state": torch.randn(1, 4, generator=g)}
              for _ in range(3)]
    plain = [policy.predict_action_chunk(f) for f in frames]
    policy.reset()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        amp = [policy.predict_action_chunk(f) for f in frames]
    for a, b in zip(plain, amp, strict=True):
        assert b.dtype == torch.float32
        torch.testing.assert_close(a, b)


def test_graph_representation_is_translation_invariant():
    torch.manual_seed(0)
    policy = P3POPolicy(small_config(representation="graph")).eval()
    x = torch.randn(2, 4, K * 3)
    shifted = x + torch.tensor([0.3, -1.0, 2.0]).repeat(K)
    assert policy.point_features(x).shape[-1] == K * (K - 1) // 2
    assert torch.allclose(
        policy.model(policy.point_features(x)), policy.model(policy.point_features(shifted)), atol=1e-5
    )
    # points (not graph) do see the translation
    points = P3POPolicy(small_config()).eval()
    assert not torch.allclose(points.point_features(x), points.point_features(shifted))


def test_inference_linear_follows_its_weights():
    torch.manual_seed(0)
    lin, ref = Linear(6, 5), torch.nn.Linear(6, 5)
    x = torch.randn(2, 3, 6)
    opt = torch.optim.SGD(lin.parameters(), lr=0.5)
    for _ in range(2):  # the cached W^T must follow every change of the weight
        ref.load_state_dict(lin.state_dict())
        with torch.no_grad():
            assert torch.allclose(lin(x), ref(x), atol=1e-6)
        lin(x).square().sum().backward()  # the training path (autograd on) is nn.Linear's
        opt.step()
        opt.zero_grad()
    with torch.no_grad():
        stale = lin(x)
        lin.load_state_dict(ref.state_dict())  # a load copies in place: the same storage
        assert not torch.allclose(lin(x), stale) and torch.allclose(lin(x), ref(x), atol=1e-6)


def test_temporal_ensembling_hand_computed():
    ens = TemporalEnsembler(coeff=0.5, chunk_size=3)
    chunks = [
        torch.tensor([[[1.0], [2.0], [3.0]]]),
        torch.tensor([[[10.0], [20.0], [30.0]]]),
        torch.tensor([[[100.0], [200.0], [300.0]]]),
    ]
    out = [ens.update(c).item() for c in chunks]
    w0, w1, w2 = 1.0, math.exp(-0.5), math.exp(-1.0)  # oldest prediction weighs most
    assert out[0] == pytest.approx(1.0)
    assert out[1] == pytest.approx((2.0 * w0 + 10.0 * w1) / (w0 + w1))
    assert out[2] == pytest.approx((3.0 * w0 + 20.0 * w1 + 100.0 * w2) / (w0 + w1 + w2))


def test_select_action_ensembles_and_chunks():
    torch.manual_seed(0)
    cfg = small_config(temporal_ensemble_coeff=0.01)
    policy = P3POPolicy(cfg).eval()
    frames = [torch.randn(1, K * 3) for _ in range(5)]
    chunks, actions = [], []
    for f in frames:  # the policy's own history == a window of the dataset, first frame repeated
        actions.append(policy.select_action({OBS_KEYPOINTS: f}))
    policy.reset()
    hist = [frames[0]] * 3
    ens = TemporalEnsembler(0.01, 3)
    for i, f in enumerate(frames):
        hist = (hist + [f])[-4:]
        chunk = policy.model(policy.point_features(torch.stack(hist, 1)))[:, -1]
        chunks.append(chunk)
        assert torch.allclose(ens.update(chunk), actions[i], atol=1e-6)
    # Executing whole chunks instead: 3 actions per model call, in order.
    cfg2 = small_config(temporal_ensemble_coeff=None, n_action_steps=3)
    policy2 = P3POPolicy(cfg2).eval()
    policy2.load_state_dict(policy.state_dict())
    out = [policy2.select_action({OBS_KEYPOINTS: f}) for f in frames[:4]]
    assert torch.allclose(torch.cat(out[:3]), chunks[0][0], atol=1e-6)
    assert torch.allclose(out[3], chunks[3][:, 0], atol=1e-6)  # re-planned with the advanced history


def test_config_errors():
    with pytest.raises(P3POError, match="representation"):
        small_config(representation="mesh")
    with pytest.raises(P3POError, match="keypoints_source"):
        small_config(keypoints_source="magic")
    with pytest.raises(P3POError, match="n_action_steps"):
        small_config(temporal_ensemble_coeff=None, n_action_steps=5)
    with pytest.raises(P3POError, match="n_action_steps=1"):
        small_config(n_action_steps=2)
    cfg = small_config()
    with pytest.raises(P3POError, match="lerobot-p3po propagate"):
        cfg.set_dataset_feature_metadata({"observation.state": {"dtype": "float32", "shape": [4]}})
    with pytest.raises(P3POError, match="4 keypoints but the dataset has 5"):
        cfg.set_dataset_feature_metadata({OBS_KEYPOINTS: {"dtype": "float32", "shape": [15]}})
    policy = P3POPolicy(cfg)
    with pytest.raises(P3POError, match="trained on 4 keypoints"):
        policy.select_action({OBS_KEYPOINTS: torch.zeros(1, 15)})
    # A policy that reads the state, handed none or another size of it.
    with_state = P3POPolicy(small_config(use_state=True))
    with pytest.raises(P3POError, match="reads a 4-D observation.state .* got none"):
        with_state.select_action({OBS_KEYPOINTS: torch.zeros(1, K * 3)})
    with pytest.raises(P3POError, match="got a 5-D one"):
        with_state.select_action({OBS_KEYPOINTS: torch.zeros(1, K * 3), "observation.state": torch.zeros(1, 5)})
    # lerobot-eval hands the env's action feature to a loaded config: another size is refused.
    loaded = small_config()
    loaded.output_features = {"action": PolicyFeature(FeatureType.ACTION, (A + 1,))}
    with pytest.raises(P3POError, match=f"trained on {A}-D actions but this env or dataset has {A + 1}-D"):
        P3POPolicy(loaded)


def test_missing_depth_is_a_clear_error():
    ann = Annotation(
        points=[[10.0, 10.0], [20, 20], [30, 30], [40, 40]],
        labels=list("abcd"),
        image_size=[64, 64],
        landmarks=LANDMARKS,
    )
    cfg = small_config(annotation=ann.to_dict(), pipeline=dataclasses.asdict(PipelineSettings()))
    policy = P3POPolicy(cfg)
    obs = {
        "observation.image": torch.zeros(1, 3, 64, 64),
        "observation.camera_intrinsics": torch.eye(3).reshape(1, 9),
        "observation.landmarks_px": torch.zeros(1, 16),
    }
    with pytest.raises(P3POError, match="--env.render_depth=true"):
        policy.select_action(obs)
    oracle = P3POPolicy(dataclasses.replace(cfg, keypoints_source="landmarks"))
    with pytest.raises(P3POError, match="landmarks_3d"):  # an env without the 3D ground truth
        oracle.select_action(obs)


def test_save_load_round_trip(tmp_path):
    torch.manual_seed(0)
    ann = Annotation(
        points=[[10.0, 10.0], [20, 20], [30, 30], [40, 40]],
        labels=list("abcd"),
        image_size=[64, 64],
        image=np.full((64, 64, 3), 7, np.uint8),
    )
    cfg = small_config(
        annotation=ann.to_dict(with_image=True),
        pipeline=dataclasses.asdict(PipelineSettings(options={"tracker": {"search_px": 4}})),
    )
    stats = {
        OBS_KEYPOINTS: {"mean": np.arange(K * 3, dtype=np.float32), "std": np.full(K * 3, 2.0, np.float32)},
        "action": {"mean": np.full(A, 0.5, np.float32), "std": np.full(A, 3.0, np.float32)},
    }
    policy = P3POPolicy(cfg, dataset_stats=stats).eval()
    policy.save_pretrained(tmp_path)
    loaded = P3POPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.annotation == cfg.annotation and loaded.config.pipeline == cfg.pipeline
    assert Annotation.from_dict(loaded.config.annotation).image.mean() == 7
    assert torch.equal(loaded.kp_mean, torch.arange(K * 3, dtype=torch.float32))
    assert torch.equal(loaded.action_std, torch.full((A,), 3.0))
    for f in [torch.randn(1, K * 3) for _ in range(4)]:
        assert torch.equal(policy.select_action({OBS_KEYPOINTS: f}), loaded.select_action({OBS_KEYPOINTS: f}))


def test_state_names_pick_the_entries_the_encoder_reads(tmp_path):
    """--policy.state_names: resolved to positions on the dataset's names at training, saved, and the
    entries left out change nothing the policy computes."""
    ann = Annotation(points=[[10.0, 10.0], [20, 20], [30, 30], [40, 40]], labels=list("abcd"),
                     image_size=[64, 64], image=np.zeros((64, 64, 3), np.uint8))
    ds = make_keypoint_dataset(tmp_path / "d", ann, episodes=2, length=4)
    cfg = P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1, state_names=["eef.x", "eef.y", "eef.z"])
    policy = make_policy(cfg, ds_meta=ds.meta).eval()
    assert policy.config.use_state is True and policy.config.state_index == [0, 1, 2]
    mean = torch.as_tensor(np.asarray(ds.meta.stats["observation.state"]["mean"]), dtype=torch.float32)
    torch.testing.assert_close(policy.state_mean, mean[:3])
    kp, state = torch.randn(2, K * 3), torch.randn(2, 4)
    other = state.clone()
    other[:, 3] += 5.0  # the gripper, not named
    x = policy.point_features(kp, state)
    assert x.shape == (2, K * 3 + 3) and torch.equal(x, policy.point_features(kp, other))
    moved = state.clone()
    moved[:, 2] += 1.0
    assert not torch.equal(x, policy.point_features(kp, moved))
    # A deployed checkpoint reads the full state the env gives and picks the same entries.
    policy.save_pretrained(tmp_path / "ck")
    loaded = P3POPolicy.from_pretrained(tmp_path / "ck").eval()
    assert loaded.config.state_index == [0, 1, 2]
    torch.testing.assert_close(loaded.point_features(kp, other), x)
    with pytest.raises(P3POError, match="drop one of the two"):
        P3POConfig(use_state=False, state_names=["eef.x"])
    with pytest.raises(P3POError, match=r"has \['eef.x', 'eef.y', 'eef.z', 'gripper'\]"):
        make_policy(P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1, state_names=["wrist"]),
                    ds_meta=ds.meta)
    # The default: every entry but the gripper's opening (named), all of them where none is a gripper's.
    default = make_policy(P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1), ds_meta=ds.meta)
    assert default.config.state_names == ["eef.x", "eef.y", "eef.z"] and default.config.state_index == [0, 1, 2]
    arm_only = dict(ds.meta.features)
    arm_only["observation.state"] = {**arm_only["observation.state"], "names": ["j1", "j2", "j3", "j4"]}
    cfg = P3POConfig()
    cfg.set_dataset_feature_metadata(arm_only)
    assert cfg.use_state is True and cfg.state_names is None and cfg.state_dim == 4
    # Fine-tuning a checkpoint saved before state_names existed (null there; lerobot-train's --policy.path
    # sets pretrained_path) keeps the whole state it was trained on.
    old = json.loads((tmp_path / "ck" / "config.json").read_text())
    old["state_names"] = old["state_index"] = None
    (tmp_path / "ck" / "config.json").write_text(json.dumps(old))
    cfg = P3POConfig.from_pretrained(tmp_path / "ck")
    cfg.pretrained_path = tmp_path / "ck"
    cfg.set_dataset_feature_metadata(dict(ds.meta.features))
    assert cfg.state_names is None and cfg.state_dim == 4
    no_state = {k: v for k, v in ds.meta.features.items() if k != "observation.state"}
    with pytest.raises(P3POError, match="which this dataset lacks"):
        P3POConfig(state_names=["eef.x"]).set_dataset_feature_metadata(no_state)


# ---- the real entry points on a tiny dataset ------------------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A real lerobot-train run of p3po (20 steps) on a tiny on-disk keypoint dataset."""
    tmp = tmp_path_factory.mktemp("p3po")
    ann = landmark_annotation()
    make_keypoint_dataset(tmp / "data", ann)
    out = tmp / "out"
    cmd = [
        str(BIN / "lerobot-train"),
        "--policy.type=p3po",
        "--dataset.repo_id=local/xarm_lift_kp",
        f"--dataset.root={tmp / 'data'}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--wandb.enable=false",
        "--steps=20",
        "--batch_size=8",
        "--num_workers=0",
        "--save_freq=20",
        "--log_freq=10",
        "--policy.dim_model=64",
        "--policy.use_amp=true",  # bf16 autocast (`make demo` on a CPU with bf16 units); lerobot-eval runs under it
        f"--output_dir={out}",
    ]
    run_ok(cmd, timeout=170)
    return tmp, out / "checkpoints" / "last" / "pretrained_model", ann


@pytest.mark.slow
def test_lerobot_train_checkpoint_reloads(trained):
    tmp, ckpt, _ = trained
    cfg = json.loads((ckpt / "config.json").read_text())
    # Trained with the defaults: the dataset's robot state is an input, saved as use_state=true.
    assert cfg["type"] == "p3po" and set(cfg["input_features"]) == {OBS_KEYPOINTS, OBS_STATE}
    assert cfg["use_state"] is True
    assert cfg["annotation"]["landmarks"] == LANDMARKS and "image_png_base64" in cfg["annotation"]
    assert cfg["pipeline"] == dataclasses.asdict(PipelineSettings())
    policy = P3POPolicy.from_pretrained(ckpt).eval()
    ds = LeRobotDataset("local/xarm_lift_kp", root=tmp / "data")
    mean = torch.as_tensor(ds.meta.stats[OBS_KEYPOINTS]["mean"], dtype=torch.float32)
    assert torch.allclose(policy.kp_mean, mean)  # the model normalises keypoints with the data's stats

    # Train/eval consistency: a dataset window through the preprocessor + model equals the same frames
    # fed one by one at deployment (keypoints arrive raw in both, the model normalises them).
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    history = [i / 15 for i in policy.config.observation_offsets]
    ds = LeRobotDataset(
        "local/xarm_lift_kp",
        root=tmp / "data",
        delta_timestamps={OBS_KEYPOINTS: history, OBS_STATE: history},
    )
    item = ds[12 + 9]  # episode 1, frame 9: a full history inside the episode
    batch = pre({k: v[None] if isinstance(v, torch.Tensor) else v for k, v in item.items()})
    for key in (OBS_KEYPOINTS, OBS_STATE):  # not normalised by the processor
        assert torch.equal(batch[key][0], item[key])
    # The model predicts normalised actions; the chunk it hands out is in the data's units.
    x = policy.point_features(batch[OBS_KEYPOINTS], batch[OBS_STATE])
    want = policy.model(x)[:, -1] * (policy.action_std + 1e-8) + policy.action_mean
    assert not torch.allclose(policy.action_std, torch.ones(A))  # the dataset's statistics, not defaults
    assert policy.config.state_names == ["eef.x", "eef.y", "eef.z"]  # the default: not the gripper
    assert not torch.allclose(policy.state_std, torch.ones(3))
    policy.reset()
    for t in range(10):
        row = ds.hf_dataset[12 + t]
        got = policy.predict_action_chunk({OBS_KEYPOINTS: row[OBS_KEYPOINTS][None], OBS_STATE: row[OBS_STATE][None]})
    assert torch.allclose(got, want, atol=1e-5)
    last = {key: item[key][-1:] for key in (OBS_KEYPOINTS, OBS_STATE)}
    action = post(policy.select_action(last))
    assert action.shape == (1, A)


@pytest.mark.slow
def test_finetune_on_other_k_is_refused(trained, tmp_path):
    _, ckpt, _ = trained
    cfg = P3POConfig.from_pretrained(ckpt)
    with pytest.raises(P3POError, match="keypoints but the dataset has 5"):
        cfg.set_dataset_feature_metadata({OBS_KEYPOINTS: {"dtype": "float32", "shape": [15]}})


@pytest.mark.slow
def test_lerobot_eval_refuses_the_wrist_yaw_action_for_a_4d_policy(trained):
    tmp, ckpt, _ = trained
    r = run([BIN / "lerobot-eval", f"--policy.path={ckpt}", "--env.type=xarm", "--env.control_yaw=true",
             "--eval.n_episodes=1", "--policy.device=cpu", f"--output_dir={tmp / 'eval_yaw'}"], timeout=170)
    assert r.returncode != 0
    assert r.stderr.strip().splitlines()[-1].endswith(
        "trained on 4-D actions but this env or dataset has 5-D ones: use the flags of its training data "
        "(the xArm's --env.control_yaw=true gives 5-D)"
    )


@pytest.mark.slow
def test_lerobot_eval_with_landmarks(trained):
    tmp, ckpt, _ = trained
    cmd = [
        str(BIN / "lerobot-eval"),
        f"--policy.path={ckpt}",
        "--env.type=xarm",
        "--eval.n_episodes=1",
        "--eval.batch_size=1",
        "--policy.device=cpu",
        "--policy.keypoints_source=landmarks",
        "--env.episode_length=30",
        f"--output_dir={tmp / 'eval'}",
    ]
    run_ok(cmd, timeout=170)
    info = json.loads((tmp / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


def test_landmark_oracle_reads_ground_truth():
    """Online keypoints from the env's observation (as lerobot-eval batches it) are the sim's truth."""
    from lerobot.envs.utils import preprocess_observation

    from lerobot_p3po.sims.xarm import LANDMARK_NAMES, XarmLiftEnv

    ann = landmark_annotation()
    cfg = small_config(
        keypoints_source="landmarks",
        annotation=ann.to_dict(with_image=True),
        pipeline=dataclasses.asdict(PipelineSettings()),
    )
    policy = P3POPolicy(cfg).eval()
    idx = [LANDMARK_NAMES.index(n) for n in LANDMARKS]
    env = XarmLiftEnv()
    try:  # two episodes side by side, as lerobot-eval --eval.batch_size=2 batches them
        obs = [env.reset(seed=1)[0]]
        truth = [env.landmarks_camera()[idx]]
        obs.append(env.reset(seed=2)[0])
        truth.append(env.landmarks_camera()[idx])
    finally:
        env.close()
    batch = preprocess_observation({k: np.stack([o[k] for o in obs]) for k in obs[0]})
    got = policy.keypoint_source()(batch).reshape(2, K, 3).numpy()
    assert np.abs(truth[0] - truth[1]).max() > 0.005  # the two scenes differ
    for i in range(2):  # hidden points too: the oracle does not go through the depth map
        np.testing.assert_allclose(got[i], truth[i], atol=1e-5)
    world = P3POPolicy(dataclasses.replace(cfg, pipeline={**cfg.pipeline, "frame": "world"})).eval()
    got_w = world.keypoint_source()(batch).reshape(2, K, 3).numpy()
    t = batch["observation.camera_extrinsics"][0].reshape(4, 4).numpy()
    np.testing.assert_allclose(got_w[0], truth[0] @ t[:3, :3].T + t[:3, 3], atol=1e-4)
    assert policy.select_action(batch).shape == (2, A)


def test_make_policy_keeps_only_keypoints(tmp_path):
    """make_policy + the processor factory on a dataset's metadata, as lerobot-train calls them."""
    ann = Annotation(
        points=[[10.0, 10.0], [20, 20], [30, 30], [40, 40]],
        labels=list("abcd"),
        image_size=[64, 64],
        image=np.zeros((64, 64, 3), np.uint8),
    )
    ds = make_keypoint_dataset(tmp_path / "d", ann, episodes=2, length=4)
    cfg = P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1, use_state=False)
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert set(policy.config.input_features) == {OBS_KEYPOINTS}
    assert policy.config.annotation["labels"] == list("abcd")
    assert policy.config.pipeline == dataclasses.asdict(PipelineSettings())
    pre, _ = make_p3po_pre_post_processors(policy.config, dataset_stats=ds.meta.stats)
    out = pre({OBS_KEYPOINTS: torch.ones(1, 12), "observation.state": torch.ones(1, 4)})
    assert torch.equal(out[OBS_KEYPOINTS], torch.ones(1, 12))
    # By default the dataset's robot state is an input too (use_state resolved from the dataset).
    auto = make_policy(P3POConfig(device="cpu", dim_model=32, n_heads=2, n_layers=1), ds_meta=ds.meta)
    assert auto.config.use_state is True
    assert set(auto.config.input_features) == {OBS_KEYPOINTS, "observation.state"}


def test_demo_and_baselines_agree_on_bf16():
    """Whether to train under bf16 autocast is asked twice (`make demo`: torch's CPU checks; the image
    baselines' bash: /proc/cpuinfo's flags); on a CPU without bf16 units autocast is 11-35x slower, so
    the two must give the same answer on this machine."""
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("demo", root / "examples" / "demo.py")
    demo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(demo)
    amp = subprocess.run(["bash", "-c", "source benchmarks/baseline_flags.sh && amp"], cwd=root,
                         capture_output=True, text=True, check=True)
    assert (amp.stdout.strip() == "--policy.use_amp=true") == demo.bf16_is_fast(), amp.stderr
    assert amp.stdout.strip() or "no bf16 units" in amp.stderr  # fp32 is said, not silent
