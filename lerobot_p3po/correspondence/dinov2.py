"""DINOv2 correspondence: the same matching step as DIFT on DINOv2 patch tokens (an alternative to DIFT).

The model is loaded with transformers' AutoModel.from_pretrained (`facebook/dinov2-small|base|...`
or a local directory). The image is not centre-cropped (a crop would move the points): it is
resized so the shorter side is at least 448 px and each side a multiple of the patch size (14),
normalised with the ImageNet statistics DINOv2 was trained with, and the last layer's patch tokens
form the (D, H/14, W/14) feature map; points come back in the pixels of the image given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from lerobot_p3po.correspondence.features import (
    FeatureCorrespondence,
    image_to_tensor,
    reference_of,
    work_size,
)
from lerobot_p3po.pretrained import from_pretrained, require

MIN_SIDE = 448  # twice DINOv2's 224 training crop: 7 px feature cells on a 224 px frame
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class DINOv2Featurizer:
    def __init__(self, model_id: str, device: str):
        require(("transformers",), "dinov2", "dino")
        from transformers import AutoModel

        self.device = torch.device(device)
        self.model = from_pretrained(
            AutoModel.from_pretrained, model_id, backend="dinov2", flag="--dinov2.model_id"
        )
        self.model.to(self.device).eval()
        patch = self.model.config.patch_size
        self.patch = int(patch[0] if isinstance(patch, (list, tuple)) else patch)
        self.mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(IMAGENET_STD, device=self.device).view(1, 3, 1, 1)

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> torch.Tensor:
        """Patch-token feature map (D, h, w) of an (H, W, 3) uint8 RGB image."""
        size = work_size(image.shape[0], image.shape[1], self.patch, MIN_SIDE)
        x = (image_to_tensor(image, size, self.device) - self.mean) / self.std
        tokens = self.model(pixel_values=x).last_hidden_state[0]  # (1 [+ registers] + h*w, D)
        h, w = size[0] // self.patch, size[1] // self.patch
        return tokens[-h * w :].T.reshape(-1, h, w).float()


@dataclass
class DINOv2Options:
    """`--dinov2.*`."""

    model_id: str = "facebook/dinov2-base"
    """Hub id or local folder of a DINOv2 model (transformers)."""
    device: str = "cpu"
    """torch device of the model."""


class DINOv2Correspondence(FeatureCorrespondence):
    """Correspondence(annotation, DINOv2Options)(image) -> (K, 2) float pixels."""

    Options = DINOv2Options

    def __init__(self, annotation, options: DINOv2Options | None = None):
        o = options or DINOv2Options()
        reference_of(annotation)  # fail on a missing reference image before loading any weights
        super().__init__(annotation, DINOv2Featurizer(o.model_id, o.device))
