"""BLR-HAC with a posterior: a Gaussian over each row theta[o], whose mean is BLR-HAC's estimate and whose
precision grows with the corrections (beyond the paper: its "uncertainty" future work).

``theta_hat = base + Delta`` exactly as :class:`~blrhac_rl.agents.blrhac.BLRHACAgent`'s ``warm_start`` (psi's
estimate during the first episode, frozen at its last output afterwards): that is the posterior *mean*. Every
entry also has a precision, ``prior_precision`` at first (fitted on the eval split by the adaptation study), and
each correction is a diagonal online Laplace update of the row acted on (:class:`~blrhac_rl.objectives.online.LaplaceLoss`):
the precision gains the softmax likelihood's curvature p (1 - p) and the mean takes one Newton step, the
gradient divided by the new precision. So early corrections move the estimate a lot and later ones little,
per location, with no learning rate to tune.

``thompson=False`` (``blrhac_bayes``) acts greedily on the mean; ``thompson=True`` (``blrhac_thompson``) acts
on one sample of the posterior per decision (its own named seed stream), and learns at the mean either way.
:meth:`BayesAgent.confidence` is the posterior predictive probability of the chosen location (the probit
approximation of the softmax: each logit scaled by 1 / sqrt(1 + pi var / 8)), what asking reads.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase

from .. import checks, keys
from ..seeding import derive_seed
from .blrhac import BLRHACAgent


class BayesAgent(BLRHACAgent):
    """BLR-HAC's warm-started mean with a diagonal Gaussian posterior per row (see the module doc).

    Args:
        model: the pretrained ``prior``-head model (psi), as for :class:`~blrhac_rl.agents.blrhac.BLRHACAgent`.
        batch_size: B, one person per batch element.
        prior_precision: the precision of every entry before any correction (> 0); None: the model's own,
            learned per location with psi (the ``prior_bayes`` head, ``blrhac_alpaca``).
        thompson: act on a posterior sample instead of the mean.
        seed: seeds the tie-breaking stream and the samples.
        device: where psi and the posterior live.
        warm_episodes: episodes per person during which psi runs (the paper's warm start: 1).
        first_sequence: for a psi trained on the authors' rack (as :class:`~.blrhac.BLRHACAgent`).
    """

    def __init__(
        self,
        model,
        batch_size: int,
        prior_precision: float | None = 1.0,
        thompson: bool = False,
        seed: int = 0,
        device: str | torch.device = "cpu",
        warm_episodes: int = 1,
        first_sequence=None,
    ):
        super().__init__(model, batch_size, update="laplace", lr=1.0, schedule="warm_start", seed=seed, device=device,
                         warm_episodes=warm_episodes, first_sequence=first_sequence)
        if prior_precision is None:
            learned = getattr(self.psi.module.head, "precision", None)
            if learned is None:
                raise ValueError("prior_precision: None takes the model's learned precision, but its head has none "
                                 "(expected the prior_bayes head)")
            prior = learned.detach().to(self.device).float().clone()  # (L,)
        else:
            prior = torch.tensor(float(checks.number(prior_precision, "prior_precision", low=0, strict=True)), device=self.device)
        self.prior_precision = prior  #: the precision before any correction: a scalar, or one per location
        self.thompson = bool(thompson)
        shape = (self.batch_size, self.num_objects, self.num_locations)
        self.precision = prior.expand(shape).clone()  #: per entry, (B, O, L)
        self.samples = torch.Generator(device=self.device).manual_seed(derive_seed(int(seed), "agent", "thompson"))
        self._mean: torch.Tensor | None = None  # the posterior mean of the decision in progress

    def new_person(self, mask: torch.Tensor | None = None) -> None:
        super().new_person(mask)
        rows = self._rows(mask)
        precision = self.precision.clone()
        precision[rows] = self.prior_precision.expand(len(rows), self.num_objects, self.num_locations)
        self.precision = precision

    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        mean = super().estimate(tensordict)
        self._mean = mean
        if not self.thompson:
            return mean
        noise = torch.randn(mean.shape, generator=self.samples, device=self.device)
        return mean + noise * self.precision.rsqrt()

    def confidence(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The posterior predictive probability of the chosen location (probit-approximated softmax over the
        vacant locations of row a_h, at the mean and variance the decision was made with)."""
        mean = self._mean if self._mean is not None else tensordict.get(keys.THETA_HAT)
        rows = torch.arange(self.batch_size, device=self.device)
        obj = tensordict.get(keys.OBJECT).to(self.device)
        scaled = mean[rows, obj] / torch.sqrt(1.0 + math.pi / 8.0 / self.precision[rows, obj])
        probs = scaled.masked_fill(~tensordict.get(keys.ACTION_MASK).to(self.device), -torch.inf).softmax(-1)
        return probs.gather(-1, tensordict.get(keys.ACTION).to(self.device).unsqueeze(-1)).squeeze(-1)

    def update(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The Laplace step of the row acted on, at the posterior mean; returns the step taken (B, L)."""
        theta, obj, mask, action, corr = self.loss.read(tensordict)
        mean = self._mean if self._mean is not None and self.thompson else theta
        rows = torch.arange(self.batch_size, device=self.device)
        gradient = self.loss.row_gradient(mean, obj, mask, action, corr)
        precision = self.precision.clone()  # a new tensor: a state handed out stays as it was
        precision[rows, obj] += self.loss.row_curvature(mean, obj, mask)
        step = gradient / precision[rows, obj]
        self.precision = precision
        self.apply_row_step(obj, step)
        return step

    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        metrics = super().learn(tensordict)
        self._mean = None
        return metrics

    def state_dict(self) -> dict[str, object]:
        return {**super().state_dict(), "precision": self.precision}

    def load_state_dict(self, state: dict[str, object]) -> None:
        precision = torch.as_tensor(state["precision"], dtype=torch.float32, device=self.device)
        if precision.shape != self.precision.shape or not bool((precision > 0).all()):
            raise ValueError(f"precision: expected positive values of shape {tuple(self.precision.shape)}")
        super().load_state_dict(state)
        self.precision = precision.clone()
