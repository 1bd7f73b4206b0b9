"""Pre/post-processors of the lerobot policy ``"tarc"``.

TARC wraps a frozen pi0 that brings its own processors (state/action normalisation, PaliGemma
tokenizer) and applies them inside ``Pi0Backbone.sample_chunk``; the steering nets read raw
64x64 pixels and the raw 8-D proprio. So TARC's own pipelines only do what every lerobot policy
does around the model: rename keys (overridable by ``lerobot-eval --rename_map``), add the batch
dim, move to the policy's device; and bring the (already unnormalised) env action back to the CPU.
"""

from __future__ import annotations

from typing import Any

import torch

from lerobot.processor import PolicyProcessorPipeline
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.lerobot_types import PolicyAction

from tarc_vla.policy.configuration_tarc import TarcConfig

__all__ = ["make_tarc_pre_post_processors"]


def make_tarc_pre_post_processors(
    config: TarcConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    """(preprocessor, postprocessor) in lerobot's standard names (``policy_preprocessor.json`` ...)."""
    steps = make_default_policy_processor_steps(config, dataset_stats)
    return make_policy_processor_pipelines(
        input_steps=[steps.rename_observations, steps.add_batch_dim, steps.to_device],
        output_steps=[steps.to_cpu],
    )
