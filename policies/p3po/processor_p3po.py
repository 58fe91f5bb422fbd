"""Pre/post processors of p3po: the default LeRobot pipeline, except that the keypoints are not
normalised here (the model normalises them itself, so that keypoints computed online at deployment,
after the preprocessor, take the same path as the dataset's)."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot_p3po.policies.p3po.configuration_p3po import OBS_KEYPOINTS, P3POConfig


def make_p3po_pre_post_processors(
    config: P3POConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    s = make_default_policy_processor_steps(config, dataset_stats)
    features = {
        k: v for k, v in {**config.input_features, **config.output_features}.items() if k != OBS_KEYPOINTS
    }
    normalize = NormalizerProcessorStep(
        features=features, norm_map=config.normalization_mapping, stats=dataset_stats
    )
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device, normalize],
        output_steps=[s.unnormalize, s.to_cpu],
    )
