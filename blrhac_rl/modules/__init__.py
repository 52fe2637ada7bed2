"""Models: the tokeniser phi, the psi backbones, the heads and the bilinear theta-policy."""

from .bilinear import BilinearPolicy, bilinear_logits, greedy_action

__all__ = ["BilinearPolicy", "bilinear_logits", "greedy_action"]
