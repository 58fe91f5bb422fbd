"""The step shared by the feature-based correspondence backends (DIFT, DINOv2), and their weight loading.

Semantic correspondence as the official P3-PO code does it: the dense feature map of each image is
upsampled (bilinear) to that image's pixel size; the reference feature vector is read at each
annotated point, and the point goes to the target pixel of highest cosine similarity.

Two deliberate differences from the official code, neither changing the method:
  - bilinear upsampling with align_corners=False (the official code uses True): a feature cell's
    centre then lands on the centre of the pixels it covers, so no sub-cell shift is introduced;
  - the reference vector is read at the clicked point itself (bilinear), not at int(x), int(y).
The target similarity map is accumulated over channel chunks, so a 1280-channel SD feature map
upsampled to 512x512 never sits in memory at once (the result is identical).
"""

from __future__ import annotations

import importlib
import os

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_p3po.errors import P3POError

_EPS = 1e-8


def sample_features(features: torch.Tensor, points: np.ndarray, image_size: tuple[int, int]) -> torch.Tensor:
    """Feature vectors (K, C) at `points` (K, 2) [x, y] pixels of an image of `image_size` (H, W).

    `features` (C, h, w) covers the whole image; the value is that of the map upsampled bilinearly
    (align_corners=False) to (H, W), read at the (sub-pixel) point.
    """
    h_img, w_img = image_size
    pts = torch.as_tensor(np.asarray(points, np.float32).reshape(-1, 2), device=features.device)
    # pixel centre x -> normalised coordinate in [-1, 1] (align_corners=False convention)
    grid = torch.stack([(2 * pts[:, 0] + 1) / w_img - 1, (2 * pts[:, 1] + 1) / h_img - 1], dim=-1)
    out = F.grid_sample(
        features[None].float(), grid[None, None], mode="bilinear", padding_mode="border", align_corners=False
    )  # (1, C, 1, K)
    return out[0, :, 0].T.contiguous()


def cosine_map(
    vectors: torch.Tensor, features: torch.Tensor, image_size: tuple[int, int], channel_chunk: int = 128
) -> torch.Tensor:
    """Cosine similarity (K, H, W) of each vector (K, C) with every pixel of `features` upsampled to (H, W)."""
    h_img, w_img = image_size
    vectors = vectors.float()
    k, c = vectors.shape
    if features.shape[0] != c:
        raise ValueError(f"feature maps have {features.shape[0]} channels but the vectors {c}")
    dot = torch.zeros(k, h_img * w_img, device=features.device)
    sq = torch.zeros(h_img * w_img, device=features.device)
    for c0 in range(0, c, channel_chunk):
        up = F.interpolate(
            features[None, c0 : c0 + channel_chunk].float(),
            size=(h_img, w_img),
            mode="bilinear",
            align_corners=False,
        )[0].reshape(-1, h_img * w_img)
        dot += vectors[:, c0 : c0 + channel_chunk] @ up
        sq += (up * up).sum(0)
    cos = dot / (sq.sqrt().clamp_min(_EPS)[None] * vectors.norm(dim=1, keepdim=True).clamp_min(_EPS))
    return cos.reshape(k, h_img, w_img)


def match_features(vectors: torch.Tensor, features: torch.Tensor, image_size: tuple[int, int]) -> np.ndarray:
    """The target pixel (K, 2) [x, y] float32 of highest cosine similarity to each reference vector."""
    cos = cosine_map(vectors, features, image_size)
    idx = cos.flatten(1).argmax(dim=1).cpu().numpy()
    w_img = image_size[1]
    return np.stack([idx % w_img, idx // w_img], axis=1).astype(np.float32)


def check_image(image: np.ndarray, what: str = "image") -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise P3POError(f"{what} must be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
    return image


def reference_of(annotation) -> tuple[np.ndarray, np.ndarray]:
    """The annotation's reference image and points, checked."""
    if getattr(annotation, "image", None) is None:
        raise P3POError(
            "the annotation has no reference image: keep the PNG next to the annotation JSON "
            "(lerobot-p3po annotate saves it)"
        )
    return check_image(annotation.image, "the reference image"), annotation.points_array


def image_to_tensor(image: np.ndarray, size: tuple[int, int], device) -> torch.Tensor:
    """(1, 3, h, w) float in [0, 1], resized (bilinear, antialiased) to `size` (h, w)."""
    x = torch.from_numpy(np.ascontiguousarray(image)).to(device).permute(2, 0, 1)[None].float() / 255.0
    if tuple(x.shape[-2:]) != tuple(size):
        x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=False, antialias=True).clamp(
            0, 1
        )
    return x


def work_size(height: int, width: int, multiple: int, min_side: int) -> tuple[int, int]:
    """Network input size: scaled up so the shorter side is at least `min_side`, each side the nearest
    multiple of `multiple` (at least one)."""
    s = max(1.0, min_side / min(height, width))
    return tuple(max(multiple, int(side * s / multiple + 0.5) * multiple) for side in (height, width))


# ---- loading (shared by the Hugging Face backends: dift, dinov2, depth_anything) ----------------


def require(modules: tuple[str, ...], backend: str, extra: str) -> None:
    """Import the backend's python packages, or say in one line which extra installs them."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise P3POError(
                f"the {backend} backend needs the python package '{name}' ({e.__class__.__name__}: {e}): "
                f'pip install "lerobot_policy_p3po[{extra}]"'
            ) from None


def _offline() -> bool:
    try:
        from huggingface_hub import constants
    except ImportError:
        return False
    return bool(constants.HF_HUB_OFFLINE)


def _one_line(e: BaseException, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def from_pretrained(load, model_id: str, *, backend: str, flag: str, **kwargs):
    """`load(model_id, **kwargs)` (a from_pretrained) from a local directory or the Hugging Face cache
    first, then from the Hub; a one-line P3POError that says how to get the weights when neither has them.

    `flag` is the command-line option that takes a local copy, e.g. "--dift.model_id".
    """
    local = os.path.isdir(model_id)
    try:
        return load(model_id, local_files_only=True, **kwargs)
    except (OSError, ValueError) as e:  # not in the cache (huggingface_hub errors are OSErrors)
        err = e
    if not local and not _offline():
        try:
            return load(model_id, **kwargs)
        except (OSError, ValueError) as e:
            err = e
    part = f" ({kwargs['subfolder']})" if kwargs.get("subfolder") else ""
    if local:
        raise P3POError(
            f"could not load the {backend} model{part} from the local directory {model_id}: "
            f"{_one_line(err)}: pass a complete copy of the model with {flag}=/path"
        ) from None
    raise P3POError(
        f"the {backend} weights '{model_id}'{part} are not reachable (offline, and not in the Hugging Face "
        f"cache): run once with network to download them, or pass a local copy with {flag}=/path "
        f"[{_one_line(err, 120)}]"
    ) from None
