"""Loss modules: behaviour cloning for pretraining (:mod:`.bc`) and the online update rules (:mod:`.online`), with
the worked ablation's two examples registered beside them (:mod:`.bc_smooth`, :mod:`.normalised`)."""

from .authors_future import AuthorsFutureLoss
from .bc import BC_LOSSES, BCLoss, bc_nll, loss_fits, make_bc_loss
from .bc_smooth import BCSmoothLoss
from .normalised import NormalisedPerceptronLoss
from .online import UPDATE_RULES, LogisticLoss, OnlineLoss, PerceptronLoss, make_online_loss

__all__ = [
    "AuthorsFutureLoss",
    "BC_LOSSES",
    "UPDATE_RULES",
    "BCLoss",
    "BCSmoothLoss",
    "LogisticLoss",
    "NormalisedPerceptronLoss",
    "OnlineLoss",
    "PerceptronLoss",
    "bc_nll",
    "loss_fits",
    "make_bc_loss",
    "make_online_loss",
]
