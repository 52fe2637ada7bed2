"""An ALPaCA-style pretraining loss (Harrison et al., 2018): psi and the posterior's prior precision learned
together, by the marginal likelihood of a person's corrections under the posterior that adapts to them.

Each training window (K steps of one person) is cut in two. psi reads the first half as its history and gives
theta_hat at the decision that follows: the posterior's mean, with the head's learned precision per location
(:class:`~blrhac_rl.modules.heads.BayesPriorHead`). The rest of the window, its current decision included, is
then played through the online diagonal Laplace filter of :class:`~blrhac_rl.agents.bayes.BayesAgent`: each
correction is first predicted by the posterior predictive (the probit-approximated softmax over the vacant
locations of its row), then learned. The loss is the mean negative log predictive probability of those
corrections, the prequential form of the marginal likelihood, differentiated through the filter into psi and
the precision. ALPaCA updates its last layer in closed form from the context as well; here psi amortises the
context and the filter adapts after it, which is what ``blrhac_alpaca`` does at test time.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from .. import keys
from ..modules.heads import BayesPriorHead
from ..modules.model import PreferenceNet


def predictive(mean_row: torch.Tensor, precision_row: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The posterior predictive over locations (B, L): the probit approximation of the softmax of a Gaussian
    row, over the vacant locations of ``mask``."""
    scaled = mean_row / torch.sqrt(1.0 + math.pi / 8.0 / precision_row)
    return scaled.masked_fill(~mask, -torch.inf).log_softmax(-1)


class MarginalLikelihoodLoss(LossModule):
    """The negative log marginal likelihood (prequential, see the module doc) of each window's later corrections.

    Reads a training batch of windows (the model's in-keys and ``correction``); writes ``loss_bc`` (what the
    training loop minimises), ``accuracy`` (the first predicted decision's argmax against its correction) and
    ``precision`` (the mean learned prior precision).
    """

    out_keys = ["loss_bc", "accuracy", "precision"]

    def __init__(self, model):
        super().__init__()
        self.model = model
        heads = [m for m in model.modules() if isinstance(m, BayesPriorHead)]
        if len(heads) != 1:
            raise ValueError("loss=marginal: expected a model with the prior_bayes head (model.head=prior_bayes)")
        self.head = heads[0]
        # the rack's layout, from the network inside whatever wraps it (DDP, torch.compile)
        self.places = next(m for m in model.modules() if isinstance(m, PreferenceNet)).places

    @property
    def in_keys(self):
        return list(getattr(self.model, "in_keys", [])) + [keys.CORRECTION]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        history = tensordict.get(keys.HISTORY)  # (B, K): the person's steps, the current decision last
        k = history.shape[-1]
        m = k // 2
        valid = history.get(keys.VALID)
        labels = history.get(keys.CORRECTION).long().clone()
        labels[:, -1] = tensordict.get(keys.CORRECTION).long()  # the current decision's correction is the label
        # psi at decision m: the window of steps 0..m (m's correction unknown), left-padded to K
        window = TensorDict({}, batch_size=tensordict.batch_size, device=tensordict.device)
        for name in (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.VALID):
            field = history.get(name)[:, : m + 1]
            if name == keys.CORRECTION:
                field = field.clone()
                field[:, -1] = -1
            pad = torch.zeros((field.shape[0], k - m - 1, *field.shape[2:]), dtype=field.dtype, device=field.device)
            window.set((keys.HISTORY, name), torch.cat([pad - 1 if name == keys.CORRECTION else pad, field], dim=1))
        objects = history.get(keys.OBJECT).long().clamp_min(0)  # padding's -1: never counted (valid False)
        racks = history.get(keys.RACK)
        window.set(keys.OBJECT, objects[:, m])
        window.set(keys.RACK, racks[:, m])
        window.set(keys.REMAINING, history.get(keys.REMAINING)[:, m])
        vacant = self.places.vacant  # a location is vacant while it has a free place
        window.set(keys.ACTION_MASK, vacant(racks[:, m]))
        mean = self.model(window).get(keys.THETA_HAT)  # (B, O, L): the posterior mean at decision m
        b, _, l = mean.shape
        precision = self.head.precision.expand_as(mean)
        rows = torch.arange(b, device=mean.device)
        counted = valid[:, m:] & valid[:, m : m + 1]  # a window whose decision m is padding counts nothing
        total, count, first = mean.new_zeros(()), mean.new_zeros(()), None
        for t in range(m, k):
            obj, mask, label, use = objects[:, t], vacant(racks[:, t]), labels[:, t].clamp_min(0), counted[:, t - m]
            row, row_precision = mean[rows, obj], precision[rows, obj]
            log_p = predictive(row, row_precision, mask)
            nll = -log_p.gather(-1, label.unsqueeze(-1)).squeeze(-1)
            total = total + torch.where(use, nll, 0.0).sum()
            count = count + use.sum()
            if first is None:
                first = ((log_p.argmax(-1) == label).float() * use).sum() / use.sum().clamp_min(1)
            if t == k - 1:
                break
            p = row.masked_fill(~mask, -torch.inf).softmax(-1)
            updated = row_precision + p * (1 - p)
            step = (p - torch.nn.functional.one_hot(label, l).to(p.dtype)) / updated
            keep = use.unsqueeze(-1)
            mean = mean.index_put((rows, obj), torch.where(keep, row - step, row))
            precision = precision.index_put((rows, obj), torch.where(keep, updated, row_precision))
        loss = total / count.clamp_min(1)
        return TensorDict({"loss_bc": loss, "accuracy": first.detach(), "precision": self.head.precision.mean().detach()},
                          batch_size=[])
