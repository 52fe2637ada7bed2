"""Loss modules: behaviour cloning for pretraining (:mod:`.bc`) and the online update rules (:mod:`.online`)."""

from .authors_future import AuthorsFutureLoss
from .bc import BC_LOSSES, BCLoss, bc_nll, make_bc_loss
from .online import UPDATE_RULES, LogisticLoss, OnlineLoss, PerceptronLoss, make_online_loss

__all__ = [
    "AuthorsFutureLoss",
    "BC_LOSSES",
    "UPDATE_RULES",
    "BCLoss",
    "LogisticLoss",
    "OnlineLoss",
    "PerceptronLoss",
    "bc_nll",
    "make_bc_loss",
    "make_online_loss",
]
