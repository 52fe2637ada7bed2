"""Label-smoothed behaviour cloning (``loss=bc_smooth``): the worked ablation's loss (``docs/ablations.md``)."""

from dataclasses import dataclass

from .. import checks
from .bc import BC_LOSSES, BCLoss


class BCSmoothLoss(BCLoss):
    """BC against a smoothed label: 1 - epsilon on the corrected location a_c and epsilon spread evenly over
    the vacant locations, so psi is not pushed to certainty by any one person's correction."""

    @dataclass
    class Settings:
        epsilon: float = 0.1  #: the label's mass spread over the vacant locations (0 is plain BC)

        def __post_init__(self):
            checks.number(self.epsilon, "epsilon", low=0.0, high=1.0)

    def __init__(self, model, epsilon: float = 0.1):
        super().__init__(model)
        self.epsilon = epsilon

    def decision_loss(self, log_p, correction, vacant):
        spread = -log_p[..., : vacant.shape[-1]].masked_fill(~vacant, 0.0).sum(-1) / vacant.sum(-1)
        return (1 - self.epsilon) * super().decision_loss(log_p, correction, vacant) + self.epsilon * spread


BC_LOSSES.register("bc_smooth", BCSmoothLoss)
