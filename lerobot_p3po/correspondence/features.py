"""The step shared by the feature-based correspondence backends (DIFT, DINOv2).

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

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_p3po.errors import P3POError
from lerobot_p3po.pretrained import check_image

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


class FeatureCorrespondence:
    """Correspondence by a featurizer (image -> (C, h, w) features): the reference vectors are read
    once at the annotated points; each new image's points are their best matches."""

    def __init__(self, annotation, featurizer):
        ref_image, points = reference_of(annotation)
        self.featurizer = featurizer
        self.reference_features = featurizer(ref_image)
        self.reference_vectors = sample_features(self.reference_features, points, ref_image.shape[:2])

    def __call__(self, image: np.ndarray) -> np.ndarray:
        image = check_image(image)
        return match_features(self.reference_vectors, self.featurizer(image), image.shape[:2])
