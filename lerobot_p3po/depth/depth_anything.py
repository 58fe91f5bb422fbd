"""Depth Anything V2 metric depth (the paper's estimated-depth variant, §IV).

Loaded with transformers' AutoModelForDepthEstimation and AutoImageProcessor from `model_id`
(default `depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf`; the official code used the
Hypersim ViT-L metric model, max depth 20 m: `...-Metric-Indoor-Large-hf`). Only metric models
are accepted: a relative model predicts disparity, not metres. The prediction is resized
(bilinear) back to the image, so the output is (H, W) float32 metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from lerobot_p3po.errors import P3POError
from lerobot_p3po.pretrained import check_image, from_pretrained, require


@dataclass
class DepthAnythingOptions:
    """`--depth_anything.*`."""

    model_id: str = "depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf"
    """Hub id or local folder of a METRIC Depth Anything model (transformers)."""
    device: str = "cpu"
    """torch device of the model."""


class DepthAnythingDepth:
    """DepthEstimator(annotation, DepthAnythingOptions)(image) -> (H, W) float32 metric depth."""

    Options = DepthAnythingOptions

    def __init__(self, annotation=None, options: DepthAnythingOptions | None = None):
        o = options or DepthAnythingOptions()
        model_id, device = o.model_id, o.device
        require(("transformers",), "depth_anything", "depth")
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation

        load = {"backend": "depth_anything", "flag": "--depth_anything.model_id"}
        self.device = torch.device(device)
        self.model = from_pretrained(AutoModelForDepthEstimation.from_pretrained, model_id, **load)
        kind = getattr(self.model.config, "depth_estimation_type", None)
        if kind != "metric":
            raise P3POError(
                f"'{model_id}' predicts {kind or 'relative'} depth, not metres: use a metric model such as "
                "--depth_anything.model_id=depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf"
            )
        self.processor = from_pretrained(AutoImageProcessor.from_pretrained, model_id, **load)
        self.model.to(self.device).eval()

    @torch.no_grad()
    def __call__(self, image: np.ndarray) -> np.ndarray:
        image = check_image(image)
        inputs = self.processor(images=image, return_tensors="pt")
        pixel_values = inputs["pixel_values"].to(self.device, next(self.model.parameters()).dtype)
        depth = self.model(pixel_values=pixel_values).predicted_depth  # (1, h, w) metres
        depth = F.interpolate(
            depth[:, None].float(), size=image.shape[:2], mode="bilinear", align_corners=False
        )
        return depth[0, 0].clamp_min(0).cpu().numpy().astype(np.float32)
