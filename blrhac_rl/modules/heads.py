"""Heads: psi's features -> location logits, with (``prior``) or without (``no_prior``) the theta inductive bias.

* ``prior`` (BLR-HAC): dropout, then one linear layer to theta_hat (B, O, L); the logits are the bilinear
  theta-policy's, ``theta_hat[a_h, :]`` with occupied locations at -inf
  (:func:`~blrhac_rl.modules.bilinear.bilinear_logits`). theta_hat is what online adaptation starts from.
* ``no_prior`` (baseline): an MLP maps ``[features, phi_s(s), phi_h(a_h)]`` of the current decision straight to
  L location logits, occupied locations at -inf (``mask_occupied=False``: not masked, in training and scoring,
  as the authors' head, whose softmax spans every token). No theta_hat. ``no_prior_linear`` is the same without
  the activation: the authors' head on their linear encoder. ``outputs`` N > L (unmasked only): N logits, the L
  locations first, then N - L that no label ever names, as the authors' head spans their 208 tokens; an argmax
  there is a decision that places nothing, so it is wrong.

Every head has ``forward(features, current, obj, action_mask) -> (logits, theta_hat or None)`` where
``current`` = ``StepEmbedding.current(...)`` (B, 2 * token_dim), or None for a head with ``reads_current = False``
(the prior heads: theta_hat[a_h] needs only the object); build one by name with :func:`make_head`.
"""

from __future__ import annotations

import torch
from torch import nn

from ..registry import Registry
from .bilinear import bilinear_logits

#: pi by name (paper: linear model for the inductive bias, MLP without it).
HEADS: Registry[type[nn.Module]] = Registry("head")


@HEADS.register("no_prior")
class NoPriorHead(nn.Module):
    """logits = MLP([features, phi_s(s), phi_h(a_h)]) masked: Dropout -> Linear -> GELU -> Linear(L)."""

    produces_theta = False
    reads_current = True  #: the logits read phi_s(s) and phi_h(a_h) of the current decision
    activation = True  #: GELU between the two layers (False: the authors' head on their linear encoder)

    def __init__(
        self, in_dim: int, current_dim: int, num_objects: int, num_locations: int, dropout: float, hidden: int,
        mask_occupied: bool = True, outputs: int = 0, **_
    ):
        super().__init__()
        if outputs and outputs < num_locations:
            raise ValueError(f"head_outputs: expected 0 or at least the {num_locations} locations, got {outputs}")
        if outputs and mask_occupied:
            raise ValueError("head_outputs: outputs beyond the locations need mask_occupied=false")
        self.mask_occupied = mask_occupied
        self.mlp = nn.Sequential(
            nn.Dropout(dropout),
            nn.Linear(in_dim + current_dim, hidden),
            *([nn.GELU()] if self.activation else []),
            nn.Linear(hidden, outputs or num_locations),
        )

    def forward(self, features, current, obj, action_mask):
        logits = self.mlp(torch.cat([features, current], dim=-1))
        return (logits.masked_fill(~action_mask, -torch.inf) if self.mask_occupied else logits), None


@HEADS.register("no_prior_linear")
class LinearNoPriorHead(NoPriorHead):
    """The authors' no-prior head on a linear encoder (their ``pred_action`` with no activation): logits =
    Linear(Linear(Dropout([features, phi_s(s), phi_h(a_h)]))), masked as ``no_prior``. Linear in a_h, it cannot
    express theta[a_h, l] (a product of a_h and the history): only what a location is worth whatever the object."""

    activation = False
    in_table1 = False  #: a fidelity variant (``backbone=authors_linear``), not one of the paper's two heads


@HEADS.register("prior")
class PriorHead(nn.Module):
    """theta_hat = Linear(Dropout(features)) reshaped (B, O, L); logits = theta_hat[a_h] masked."""

    produces_theta = True
    reads_current = False  #: the bilinear policy reads a_h alone, so phi of the current decision is not computed

    def __init__(self, in_dim: int, current_dim: int, num_objects: int, num_locations: int, dropout: float, **_):
        super().__init__()
        self.num_objects, self.num_locations = num_objects, num_locations
        self.dropout = nn.Dropout(dropout)
        self.linear = nn.Linear(in_dim, num_objects * num_locations)

    def forward(self, features, current, obj, action_mask):
        theta_hat = self.linear(self.dropout(features)).view(-1, self.num_objects, self.num_locations)
        return bilinear_logits(theta_hat, obj, action_mask), theta_hat


@HEADS.register("prior_bayes")
class BayesPriorHead(PriorHead):
    """The prior head plus a learned prior precision per location (``precision``, (L,)): how far, on average,
    the person's theta row lies from psi's estimate, pretrained with it by the marginal likelihood of the
    person's later corrections (:class:`~blrhac_rl.objectives.marginal.MarginalLikelihoodLoss`, the
    ``blrhac_alpaca`` method). Its outputs are the prior head's."""

    #: the pretraining loss that fits the precision (BC_LOSSES name); studies pretrain this head with it
    pretraining_loss = "marginal"
    #: not one of Table 1's heads (the paper compares prior and no_prior); it serves blrhac_alpaca
    in_table1 = False

    def __init__(self, in_dim: int, current_dim: int, num_objects: int, num_locations: int, dropout: float, **_):
        super().__init__(in_dim, current_dim, num_objects, num_locations, dropout)
        self.log_precision = nn.Parameter(torch.zeros(num_locations))

    @property
    def precision(self) -> torch.Tensor:
        return self.log_precision.exp()


def default_loss(head: str) -> str:
    """The pretraining loss (``objectives.bc.BC_LOSSES``) a model with ``head`` is trained with unless a run says
    otherwise: the head's own (``pretraining_loss``; ``prior_bayes``: ``marginal``), else behaviour cloning."""
    return getattr(HEADS[head], "pretraining_loss", None) or "bc"


def table1_heads() -> list[str]:
    """The heads Table 1 compares by default (registry order): those not marked ``in_table1 = False``."""
    return [name for name in HEADS.names() if getattr(HEADS[name], "in_table1", True)]


def make_head(
    name: str,
    in_dim: int,
    current_dim: int,
    num_objects: int,
    num_locations: int,
    dropout: float = 0.0,
    hidden: int | None = None,
    mask_occupied: bool = True,
    outputs: int = 0,
) -> nn.Module:
    """The head registered as ``name`` (see :data:`HEADS`); ``hidden`` defaults to ``in_dim``; ``outputs``: the
    no-prior head's logits (0 = the L locations)."""
    return HEADS.build(
        name,
        in_dim=in_dim,
        current_dim=current_dim,
        num_objects=num_objects,
        num_locations=num_locations,
        dropout=dropout,
        hidden=hidden or in_dim,
        mask_occupied=mask_occupied,
        outputs=outputs,
    )
