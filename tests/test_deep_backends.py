"""The deep vision backends (DIFT, DINOv2, Depth Anything, CoTracker) through their real loading paths.

No network here: no pretrained weights. Each Hugging Face backend is run on a tiny *random* model
built from a config, saved with save_pretrained in the layout of the real repository (an SD-2.1 repo
for DIFT: unet/ vae/ text_encoder/ tokenizer/ scheduler/), and loaded back by the backend through
the same from_pretrained calls a user's Hub id goes through (a local directory as model_id).
Random weights say nothing about accuracy, so the assertions are ones that hold for any weights:
shapes, ranges, determinism, and self-correspondence (the reference image maps its clicked points
onto themselves when the features around them are distinct); the matching step itself is checked
on hand-made features where the answer is known.

CoTracker: the real model (CC-BY-NC code from GitHub, weights from a URL) is not loadable offline.
A local torch.hub repository made here exposes a small stand-in that follows CoTracker3's online
protocol and state layout and asserts it is driven correctly (float 0-255 (B,T,3,H,W) chunks,
queries (B,N,3) with the support grid, windows starting at its online index); it tracks a moving
square by its centroid. That tests our windowing / query / support-grid plumbing, not CoTracker.
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence import make_correspondence
from lerobot_p3po.depth import make_depth
from lerobot_p3po.tracking import make_tracker
from lerobot_p3po.correspondence.features import cosine_map, match_features, sample_features
from lerobot_p3po.pretrained import require
from lerobot_p3po.correspondence.dift import DIFTOptions
from lerobot_p3po.correspondence.dinov2 import DINOv2Options
from lerobot_p3po.depth.depth_anything import DepthAnythingOptions
from lerobot_p3po.tracking.cotracker import CoTrackerOptions
from lerobot_p3po.errors import P3POError

POINTS = [[20.0, 21.0], [41.0, 30.0], [30.0, 44.0]]  # >= 8 px from the border: distinct features


def textured(h=64, w=64, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (h // 4, w // 4, 3), dtype=np.uint8)
    return np.kron(coarse, np.ones((4, 4, 1), np.uint8))[:h, :w]


def annotation(image: np.ndarray, points=POINTS) -> Annotation:
    ann = Annotation(
        points=[list(p) for p in points],
        labels=[f"p{i}" for i in range(len(points))],
        image_size=list(image.shape[:2]),
    )
    ann.image = image
    return ann.validate()


def assert_one_line(err: pytest.ExceptionInfo, *needles: str) -> None:
    msg = str(err.value)
    assert "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg


# ---- the matching step on hand-made features ------------------------------------------------------


def test_matching_finds_shifted_full_resolution_features():
    rng = np.random.default_rng(1)
    ref = torch.from_numpy(rng.normal(size=(8, 40, 50)).astype(np.float32))
    target = torch.roll(ref, shifts=(3, -5), dims=(1, 2))  # content moves 3 px down, 5 px left
    pts = np.array([[10, 10], [30, 20], [25, 33]], np.float32)
    vec = sample_features(ref, pts, (40, 50))
    assert torch.allclose(vec, ref[:, pts[:, 1].astype(int), pts[:, 0].astype(int)].T, atol=1e-5)
    out = match_features(vec, target, (40, 50))
    assert out.dtype == np.float32 and out.shape == (3, 2)
    np.testing.assert_array_equal(out, pts + np.array([-5, 3], np.float32))


def test_matching_upsamples_coarse_features_without_a_shift():
    """Features at 1/8 resolution: a one-cell shift of the map is an exact 8 px shift of the image."""
    rng = np.random.default_rng(2)
    ref = torch.from_numpy(rng.normal(size=(16, 8, 8)).astype(np.float32))
    target = torch.zeros_like(ref)
    target[:, :, 1:] = ref[:, :, :-1]  # one cell to the right
    target[:, :, 0] = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    pts = np.array([[13, 17], [22, 40], [37, 29], [30, 51]], np.float32)  # away from the borders
    out = match_features(sample_features(ref, pts, (64, 64)), target, (64, 64))
    np.testing.assert_array_equal(out, pts + np.array([8, 0], np.float32))
    # the same geometry onto a target of another size: points come back in its pixels (x2)
    out2 = match_features(sample_features(ref, pts, (64, 64)), target, (128, 128))
    assert np.abs(out2 - (pts + [8, 0]) * 2).max() <= 1.0


def test_cosine_map_channel_chunks_do_not_change_the_result():
    rng = np.random.default_rng(3)
    feats = torch.from_numpy(rng.normal(size=(10, 6, 7)).astype(np.float32))
    vec = torch.from_numpy(rng.normal(size=(4, 10)).astype(np.float32))
    a = cosine_map(vec, feats, (24, 28), channel_chunk=3)
    b = cosine_map(vec, feats, (24, 28), channel_chunk=1000)
    assert a.shape == (4, 24, 28) and torch.allclose(a, b, atol=1e-5)
    assert a.abs().max() <= 1 + 1e-5


# ---- tiny random Hugging Face models saved as their real repositories lay them out --------------


@pytest.fixture(scope="module")
def tiny_sd(tmp_path_factory) -> Path:
    """A random Stable Diffusion repo (SD-2.1 layout), 4 UNet levels so up_blocks[1] is 1/16 like SD."""
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    root = tmp_path_factory.mktemp("tiny-sd")
    torch.manual_seed(0)
    UNet2DConditionModel(
        sample_size=8,
        block_out_channels=(32, 32, 32, 64),
        layers_per_block=1,
        norm_num_groups=8,
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        cross_attention_dim=32,
        attention_head_dim=4,
    ).save_pretrained(root / "unet")
    AutoencoderKL(
        block_out_channels=(8, 16, 16, 16),
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        latent_channels=4,
        norm_num_groups=8,
        layers_per_block=1,
    ).save_pretrained(root / "vae")
    DDIMScheduler(beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012).save_pretrained(
        root / "scheduler"
    )
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c], vocab[c + "</w>"] = len(vocab), len(vocab) + 1
    CLIPTokenizer(vocab=vocab, merges=[], model_max_length=16).save_pretrained(root / "tokenizer")
    CLIPTextModel(
        CLIPTextConfig(
            vocab_size=len(vocab),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=16,
            projection_dim=32,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
        )
    ).save_pretrained(root / "text_encoder")
    return root


@pytest.fixture
def small_dift(monkeypatch):
    from lerobot_p3po.correspondence import dift

    monkeypatch.setattr(dift, "MIN_SIDE", 64)  # feed the 64 px test image as is (users: >= 512)
    return dift


def test_dift_real_path_self_correspondence(tiny_sd, small_dift):
    img = textured()
    opts = asdict(DIFTOptions(model_id=str(tiny_sd), ensemble_size=2))
    corr = make_correspondence("dift", annotation(img), opts)
    assert corr.reference_features.shape == (32, 4, 4)  # up_blocks[1]: 1/16 of the input
    out = corr(img)
    assert out.shape == (3, 2) and out.dtype == np.float32
    assert (out >= 0).all() and (out[:, 0] <= 63).all() and (out[:, 1] <= 63).all()
    assert np.abs(out - np.array(POINTS)).max() <= 1.0, out
    np.testing.assert_array_equal(corr(img), out)  # noise is seeded per image: deterministic
    other = corr(textured(48, 80, seed=5))  # another size: points in its own pixels
    assert other.shape == (3, 2) and (other[:, 0] <= 79).all() and (other[:, 1] <= 47).all()


def test_dift_rejects_bad_options_in_one_line(tiny_sd, small_dift):
    with pytest.raises(P3POError) as e:
        make_correspondence(
            "dift",
            annotation(textured()),
            {"model_id": str(tiny_sd), "t": 50, "up_ft_index": 9, "ensemble_size": 1, "prompt": "", "device": "cpu"},
        )
    assert_one_line(e, "--dift.up_ft_index")


def test_dift_missing_weights_offline_is_one_line(monkeypatch, tmp_path):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(P3POError) as e:
        make_correspondence(
            "dift", annotation(textured()), asdict(DIFTOptions(model_id="nobody/no-such-sd"))
        )
    assert_one_line(e, "nobody/no-such-sd", "--dift.model_id=/path", "network")
    (tmp_path / "unet").mkdir()  # a local directory that is not a complete SD repo
    with pytest.raises(P3POError) as e:
        make_correspondence("dift", annotation(textured()), asdict(DIFTOptions(model_id=str(tmp_path))))
    assert_one_line(e, "local directory", "--dift.model_id=/path")


def test_missing_extra_says_which_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "diffusers", None)  # `import diffusers` now raises ImportError
    with pytest.raises(P3POError) as e:
        make_correspondence("dift", annotation(textured()), asdict(DIFTOptions()))
    assert_one_line(e, 'pip install "lerobot_policy_p3po[dift]"')
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(P3POError) as e:
        require(("transformers",), "depth_anything", "depth")
    assert_one_line(e, 'pip install "lerobot_policy_p3po[depth]"')


@pytest.fixture(scope="module")
def tiny_dinov2(tmp_path_factory) -> Path:
    from transformers import Dinov2Config, Dinov2Model

    root = tmp_path_factory.mktemp("tiny-dinov2")
    torch.manual_seed(0)
    Dinov2Model(
        Dinov2Config(
            hidden_size=32,
            num_hidden_layers=2,
            num_attention_heads=2,
            intermediate_size=64,
            patch_size=14,
            image_size=56,
        )
    ).save_pretrained(root)
    return root


def test_dinov2_real_path_self_correspondence(tiny_dinov2, monkeypatch):
    from lerobot_p3po.correspondence import dinov2

    monkeypatch.setattr(dinov2, "MIN_SIDE", 112)
    for img in (textured(), textured(48, 80, seed=7)):
        corr = make_correspondence(
            "dinov2", annotation(img), asdict(DINOv2Options(model_id=str(tiny_dinov2)))
        )
        h, w = dinov2.work_size(*img.shape[:2], 14, 112)
        assert corr.reference_features.shape == (32, h // 14, w // 14)
        out = corr(img)
        assert out.shape == (3, 2) and out.dtype == np.float32
        assert np.abs(out - np.array(POINTS)).max() <= 1.0, out


def test_dinov2_missing_weights_offline_is_one_line(monkeypatch):
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(P3POError) as e:
        make_correspondence(
            "dinov2", annotation(textured()), asdict(DINOv2Options(model_id="nobody/no-dino"))
        )
    assert_one_line(e, "--dinov2.model_id=/path")


def _tiny_depth_anything(root: Path, kind: str) -> Path:
    from transformers import (
        DepthAnythingConfig,
        DepthAnythingForDepthEstimation,
        Dinov2Config,
        DPTImageProcessor,
    )

    torch.manual_seed(0)
    backbone = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=4,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=56,
        out_indices=[1, 2, 3, 4],
        reshape_hidden_states=False,
    )
    cfg = DepthAnythingConfig(
        backbone_config=backbone,
        reassemble_hidden_size=32,
        neck_hidden_sizes=[8, 16, 32, 32],
        fusion_hidden_size=16,
        head_hidden_size=8,
        depth_estimation_type=kind,
        max_depth=20,
    )  # transformers 5: max_depth must be an int
    DepthAnythingForDepthEstimation(cfg).save_pretrained(root)
    # as the real repos: keep the aspect ratio, sides multiples of 14 (518 there, 56 here)
    DPTImageProcessor(
        size={"height": 56, "width": 56}, keep_aspect_ratio=True, ensure_multiple_of=14, do_pad=False
    ).save_pretrained(root)
    return root


def test_depth_anything_real_path(tmp_path):
    root = _tiny_depth_anything(tmp_path / "metric", "metric")
    depth = make_depth("depth_anything", None, asdict(DepthAnythingOptions(model_id=str(root))))
    img = textured(48, 64)
    d = depth(img)
    assert d.shape == (48, 64) and d.dtype == np.float32
    assert np.isfinite(d).all() and (d > 0).all() and (d <= 20).all()


def test_depth_anything_rejects_relative_and_missing_models(tmp_path, monkeypatch):
    import huggingface_hub.constants

    root = _tiny_depth_anything(tmp_path / "relative", "relative")
    with pytest.raises(P3POError) as e:
        make_depth("depth_anything", None, {"model_id": str(root), "device": "cpu"})
    assert_one_line(e, "metric")
    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    with pytest.raises(P3POError) as e:
        make_depth("depth_anything", None, asdict(DepthAnythingOptions(model_id="nobody/no-depth")))
    assert_one_line(e, "--depth_anything.model_id=/path")


# ---- CoTracker: a local torch.hub repo with a stand-in that follows the online protocol ----------

HUBCONF = '''
import torch


def _centroid(frames):  # (T, 3, H, W) float 0-255 -> (T, 2) [x, y] of the bright (green) pixels
    mask = (frames[:, 1] > 128).float()
    ys = torch.arange(frames.shape[2], dtype=torch.float32)[None, :, None]
    xs = torch.arange(frames.shape[3], dtype=torch.float32)[None, None, :]
    n = mask.sum((1, 2))
    return torch.stack([(mask * xs).sum((1, 2)) / n, (mask * ys).sum((1, 2)) / n], dim=-1)


class _Core(torch.nn.Module):
    """Keeps its online state as CoTracker3 does (online_* attributes, query features added in place)."""

    def init_video_online_processing(self):
        self.online_ind = 0
        self.online_track_feat = [None]
        self.online_coords_predicted = None


class StandIn(torch.nn.Module):
    def __init__(self, window_len):
        super().__init__()
        self.model = _Core()
        self.step = window_len // 2
        self.window_len = window_len
        self.log = []

    def forward(self, video_chunk, is_first_step=False, queries=None, add_support_grid=False):
        assert video_chunk.dtype == torch.float32 and video_chunk.ndim == 5 and video_chunk.shape[2] == 3
        assert video_chunk.max() > 200, "frames must be float 0-255"
        B, T, _, H, W = video_chunk.shape
        m = self.model
        if is_first_step:
            assert queries.shape[0] == B and queries.shape[2] == 3 and (queries[..., 0] == 0).all()
            m.init_video_online_processing()
            self.queries = queries.clone()
            self.log.append(("first", T, queries.shape[1]))
            return None, None
        assert T <= self.window_len and (m.online_ind == 0 or T >= self.step), (m.online_ind, T)
        ids = video_chunk[0, :, 0, 0, 0].round().long().tolist()  # frame index drawn in pixel (0, 0)
        assert ids == list(range(m.online_ind, m.online_ind + T)), (ids, m.online_ind)
        if m.online_ind == 0:  # query features: accumulated in place, like CoTracker's online_track_feat
            if m.online_track_feat[0] is None:
                m.online_track_feat[0] = torch.zeros(2)
            m.online_track_feat[0] += _centroid(video_chunk[0, :1])[0]
        coords = self.queries[0, None, :, 1:] + (_centroid(video_chunk[0]) - m.online_track_feat[0])[:, None]
        prev = m.online_coords_predicted
        pred = coords[None] if prev is None else torch.cat([prev[:, : m.online_ind], coords[None]], dim=1)
        self.log.append(("window", m.online_ind, T))
        m.online_ind += self.step
        m.online_coords_predicted = pred
        # visibility * confidence, as a float: on the bright square or not
        xy = pred[0, -1].round().long()
        xy[:, 0] = xy[:, 0].clamp(0, W - 1)
        xy[:, 1] = xy[:, 1].clamp(0, H - 1)
        on = video_chunk[0, -1, 1][xy[:, 1], xy[:, 0]] > 128
        vis = torch.where(on, 0.9, 0.1)[None, None].expand(B, pred.shape[1], -1)
        return pred, vis


def cotracker3_online(**kwargs):
    return StandIn(window_len=8)
'''


@pytest.fixture
def hub_repo(tmp_path) -> Path:
    (tmp_path / "hubconf.py").write_text(HUBCONF)
    return tmp_path


def square_video(n=30, h=64, w=64) -> tuple[list[np.ndarray], np.ndarray]:
    """A white 12 px square moving (+1, +0.5) px per frame; the frame index drawn in pixel (0, 0)."""
    frames, shifts = [], []
    for t in range(n):
        f = np.zeros((h, w, 3), np.uint8)
        x0, y0 = 10 + t, 12 + t // 2
        f[y0 : y0 + 12, x0 : x0 + 12] = 255
        f[0, 0, 0] = t
        frames.append(f)
        shifts.append([t, t // 2])
    return frames, np.array(shifts, np.float32)


def test_cotracker_online_protocol_through_torch_hub(hub_repo):
    frames, shifts = square_video()
    pts = np.array([[12.0, 14.0], [20.0, 20.0], [50.0, 50.0]], np.float32)  # the last one on the background
    opts = asdict(CoTrackerOptions(repo=str(hub_repo)))
    tracker = make_tracker("cotracker", annotation(frames[0], pts.tolist()), opts)
    vis0 = tracker.init(frames[0], pts)
    assert vis0.shape == (3,) and vis0.all()
    first = tracker.model.log[0]
    assert first == ("first", 1, 3 + 6 * 6)  # queries + the 6x6 support grid
    for t in range(1, len(frames)):
        out, vis = tracker.track(frames[t])
        assert out.shape == (3, 2) and out.dtype == np.float32 and vis.dtype == bool
        np.testing.assert_allclose(out, pts + shifts[t], atol=1e-4, err_msg=f"frame {t}")
        np.testing.assert_array_equal(vis, [True, True, False])  # threshold 0.6 on the model's 0.9 / 0.1
    # the windows the model kept (state not restored) are exactly the demo's: 2*step frames every step
    step = tracker.step
    kept = [(s, n) for _, s, n in tracker.model.log[1:] if n == 2 * step]
    assert (
        kept == [(i * step, 2 * step) for i in range(len(kept))]
        and len(kept) == (len(frames) - 2 * step) // step + 1
    )
    # a new video starts over
    frames2 = [f.copy() for f in frames[5:12]]
    for i, f in enumerate(frames2):
        f[0, 0, 0] = i
    tracker.init(frames2[0], pts + shifts[5])
    for t in range(1, len(frames2)):
        out, _ = tracker.track(frames2[t])
        np.testing.assert_allclose(out, pts + shifts[5 + t], atol=1e-4)


def test_cotracker_unreachable_is_one_line(tmp_path):
    with pytest.raises(P3POError) as e:  # a local directory that is not a torch.hub repo
        make_tracker("cotracker", None, asdict(CoTrackerOptions(repo=str(tmp_path))))
    assert_one_line(e, "--cotracker.repo=/path/to/co-tracker")
    with pytest.raises(P3POError) as e:  # GitHub offline, not in torch.hub's cache
        make_tracker("cotracker", None, asdict(CoTrackerOptions(repo="nobody/no-such-tracker")))
    assert_one_line(e, "network", "--cotracker.repo")


def test_cotracker_track_before_init(hub_repo):
    tracker = make_tracker("cotracker", None, asdict(CoTrackerOptions(repo=str(hub_repo))))
    with pytest.raises(P3POError):
        tracker.track(np.zeros((8, 8, 3), np.uint8))


def test_dift_copy_without_tokenizer_is_refused(tiny_sd, small_dift, tmp_path):
    """transformers 5 silently builds an empty tokenizer when tokenizer/ is missing: we refuse it."""
    import shutil

    broken = shutil.copytree(tiny_sd, tmp_path / "sd", ignore=shutil.ignore_patterns("tokenizer"))
    with pytest.raises(P3POError) as e:
        make_correspondence("dift", annotation(textured()), asdict(DIFTOptions(model_id=str(broken))))
    assert_one_line(e, "tokenizer", "--dift.model_id=/path")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_dift_on_cuda_float16(tiny_sd, small_dift):
    img = textured()
    corr = make_correspondence(
        "dift", annotation(img), asdict(DIFTOptions(model_id=str(tiny_sd), ensemble_size=2, device="cuda"))
    )
    assert corr.featurizer.dtype == torch.float16
    out = corr(img)
    assert out.shape == (3, 2) and np.abs(out - np.array(POINTS)).max() <= 1.0, out
