"""Models: the tokeniser phi, the psi backbones, the heads and the bilinear theta-policy."""

from .backbones import BACKBONES, CausalTransformer, DeepLinear, MLP, ShallowLinear, make_backbone, set_activation_checkpointing
from .bilinear import BilinearPolicy, bilinear_logits, greedy_action
from .heads import HEADS, NoPriorHead, PriorHead, make_head
from .model import AUTHORS, IN_KEYS, ModelConfig, PreferenceModel, PreferenceNet, config_from_dict, make_model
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
    "IN_KEYS",
    "PreferenceModel",
    "PreferenceNet",
    "PriorHead",
    "ShallowLinear",
    "StepEmbedding",
    "Vocabulary",
    "bilinear_logits",
    "config_from_dict",
    "greedy_action",
    "make_backbone",
    "set_activation_checkpointing",
    "make_head",
    "make_model",
]
