"""Grasp models: LITv2 backbone (HiLo attention), grasp heads, registry, checkpoints.

Public entry points::

    from fvitgrasp.models import create_model, list_models, GraspModel, ModelConfig
    from fvitgrasp.models.checkpoint_io import save_checkpoint, load_checkpoint
    from fvitgrasp.models.litv2 import LITv2, checkpoint_filter_fn, load_official_backbone
    from fvitgrasp.models.fast import optimize_for_inference
"""

from fvitgrasp.models.heads import HEAD_OUT_DIMS, GraspHead
from fvitgrasp.models.registry import GraspModel, ModelConfig, create_model, create_model_from_config, get_config, list_models

__all__ = [
    "HEAD_OUT_DIMS",
    "GraspHead",
    "GraspModel",
    "ModelConfig",
    "create_model",
    "create_model_from_config",
    "get_config",
    "list_models",
]
