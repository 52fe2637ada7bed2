"""Models: the tokeniser phi, the psi backbones, the heads and the bilinear theta-policy."""

from .backbones import BACKBONES, CausalTransformer, DeepLinear, MLP, ShallowLinear, make_backbone
from .bilinear import BilinearPolicy, bilinear_logits, greedy_action
from .heads import HEADS, NoPriorHead, PriorHead, make_head
from .model import (
    AUTHORS,
    ModelConfig,
    PreferenceModel,
    check_model_signature,
    config_from_dict,
    make_model,
    model_signature,
)
from .tokens import EMPTY, MASK, NUM_SPECIAL, PAD, StepEmbedding, Vocabulary

__all__ = [
    "AUTHORS",
    "BACKBONES",
    "EMPTY",
    "HEADS",
    "MASK",
    "MLP",
    "NUM_SPECIAL",
    "PAD",
    "BilinearPolicy",
    "CausalTransformer",
    "DeepLinear",
    "ModelConfig",
    "NoPriorHead",
    "PreferenceModel",
    "PriorHead",
    "ShallowLinear",
    "StepEmbedding",
    "Vocabulary",
    "bilinear_logits",
    "check_model_signature",
    "config_from_dict",
    "greedy_action",
    "make_backbone",
    "make_head",
    "make_model",
    "model_signature",
]
