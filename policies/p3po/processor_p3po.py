"""Pre/post processors of p3po: LeRobot's default pipeline without its normaliser steps. The model
normalises keypoints, state and actions itself (modeling_p3po), so that keypoints computed online
at deployment (after the preprocessor) and the history it reads from memory in training take the
same path as the dataset's rows."""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    PolicyAction,
    PolicyProcessorPipeline,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)
from lerobot_p3po.policies.p3po.configuration_p3po import P3POConfig


def make_p3po_pre_post_processors(
    config: P3POConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
    **kwargs,
) -> tuple[
    PolicyProcessorPipeline[dict[str, Any], dict[str, Any]],
    PolicyProcessorPipeline[PolicyAction, PolicyAction],
]:
    s = make_default_policy_processor_steps(config, dataset_stats)
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.to_device],
        output_steps=[s.to_cpu],
    )
