"""The normalised perceptron (``adapt.update=normalised``): the worked ablation's rule (``docs/ablations.md``)."""

import torch

from .online import UPDATE_RULES, PerceptronLoss


def row_scale(theta, obj, mask):
    """The RMS of row a_h of theta_hat over the vacant locations, at least 1 (B,): the estimate's own scale."""
    row = theta[torch.arange(theta.shape[0], device=theta.device), obj].detach()
    return (row.square().masked_fill(~mask, 0.0).sum(-1) / mask.sum(-1)).sqrt().clamp_min(1.0)


class NormalisedPerceptronLoss(PerceptronLoss):
    """The perceptron's step in units of theta_hat's own scale: (phi_r(a_r) - phi_r(a_c)) times the row's
    :func:`row_scale`, so alpha is one fraction of the estimate whether psi's theta_hat is large or small."""

    @staticmethod
    def analytic_flops(num_vacant: int) -> int:
        """2 V - 1 for the squares and their sum, 3 for the mean, root and floor, 2 for the scaled +-1 steps."""
        return 2 * num_vacant + 4

    def per_element(self, theta, obj, mask, action, corr):
        return super().per_element(theta, obj, mask, action, corr) * row_scale(theta, obj, mask)

    def row_gradient(self, theta, obj, mask, action, corr):
        return super().row_gradient(theta, obj, mask, action, corr) * row_scale(theta, obj, mask).unsqueeze(-1)


UPDATE_RULES.register("normalised", NormalisedPerceptronLoss)
