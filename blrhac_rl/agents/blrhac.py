"""BLR-HAC: a frozen pretrained prior psi bootstraps a shallow linear learner (paper Sec. "Bootstrapping Shallow
Linear Models for Fast, Online Adaptation").

The pretrained ``prior``-head model M = head(psi(phi(history))) maps the person's last K steps to an estimate
theta_hat (B, O, L) of their preference; the agent acts greedily with the bilinear policy on that estimate and
adapts it online with the paper's rule after every correction,
``theta_hat <- theta_hat - alpha (phi_h(a_h) phi_r(a_r)^T - phi_h(a_h) phi_r(a_c)^T)`` (or the online logistic
rule). psi itself is never trained at test time (except by the ``authors`` warm start, below). In every schedule
``theta_hat = base + Delta``: the online steps accumulate in Delta (theta_hat is linear in Delta, so the rule's
gradient with respect to Delta is its gradient with respect to theta_hat), and the schedule says what ``base`` is.

* ``warm_start`` (default, the paper's method as the authors' evaluator runs it): during the person's first
  ``warm_episodes`` episode(s) psi runs at every decision, ``base = psi(history_t)``; when the warm-up ends,
  ``base`` is frozen at psi's last output and psi never runs again: from then on every decision is the bilinear
  policy alone (O x L work) and every correction a rank-one update. ``init="authors"`` freezes ``base``
  as the authors' evaluator does instead: 5 plain SGD steps on (a per-person copy of) psi over the warm-up
  decisions, then the mean of the fine-tuned psi's outputs over those decisions; during the warm-up it acts with
  psi alone and Delta is added when the warm-up ends, as theirs does (their stationary ``eval_online``).
  ``init="authors_sum"`` is their nonstationary ``eval_online_switching`` (issue 16, fact 3): it acts with psi
  alone during the warm-up, applies no online step there, and freezes ``base`` at the *sum* of psi's outputs
  over the warm-up's decisions that have a choice (>= 2 vacant locations; their loop skips the forced last one)
  divided by one less than their number (their last loop index: L - 2 for L - 1 decisions).
* ``once``: psi initialises ``base`` at the person's first decision and is not called again (an ablation).
* ``every_step``: psi re-runs on the live history at every decision, ``theta_hat_t = psi(history_t) + Delta_t``:
  in-context adaptation by the transformer on top of the online rule, at a transformer forward per decision.
  An extension, not the paper's method (the paper's BLR-HAC has the O x L inference cost of the linear model).
"""

from __future__ import annotations


import torch
from tensordict import TensorDict, TensorDictBase

from .. import checks, keys
from ..modules.model import frozen_copy
from .base import OnlineAgent, psi_history
from .per_person import FINETUNE_LOSSES, PersonModels

SCHEDULES = ("warm_start", "once", "every_step")
WARM_START_INITS = ("last", "authors", "authors_sum")


def check_prior_model(model, who: str) -> None:
    """Refuse anything but a :class:`~blrhac_rl.modules.model.PreferenceModel` with the ``prior`` head."""
    config = getattr(model, "config", None)
    if not isinstance(model, torch.nn.Module) or config is None or not hasattr(model, "num_objects"):
        raise TypeError(
            f"{who}: expected a PreferenceModel (blrhac_rl.modules.make_model / checkpoint.load_model), "
            f"got {type(model).__name__}"
        )
    if not getattr(model, "produces_theta", False):
        raise ValueError(
            f"{who}: expected a model with head='prior' or 'prior_bayes' (it must emit theta_hat to act and adapt "
            f"with), got head={config.head!r} (backbone={config.backbone!r})"
        )


def correction_of(tensordict: TensorDictBase) -> torch.Tensor:
    """``("next", "correction")`` of a tensordict after ``env.step``, with a clear error when absent."""
    key = ("next", keys.CORRECTION)
    correction = tensordict.get(key, None)  # a get, not a scan of every nested key: learn runs per correction
    if correction is None:
        raise KeyError(f"learn: tensordict lacks {key}; call learn on the output of env.step")
    return correction


class BLRHACAgent(OnlineAgent):
    """theta_hat = base + Delta, with ``base`` from psi as the schedule says (see the module doc).

    Args:
        model: the pretrained ``prior``-head :class:`~blrhac_rl.modules.model.PreferenceModel` (psi); the paper's
            is the causal transformer, but any backbone with the prior head works. The agent keeps a frozen
            deep copy (eval mode, ``requires_grad=False``) as :attr:`psi`; it never changes.
        batch_size: B, one person per batch element.
        update: the online rule, ``"perceptron"`` (the paper's) or ``"logistic"``.
        lr: alpha >= 0 (0 keeps theta_hat at ``base``).
        schedule: ``"warm_start"``, ``"once"`` or ``"every_step"``.
        seed: seeds the tie-breaking stream.
        device: where psi, the history and the estimates live.
        warm_episodes: ``warm_start``: episodes per person during which psi runs (the authors: 1).
        init: ``warm_start``: ``"last"`` (psi's last output), ``"authors"`` (fine-tune, then mean output) or
            ``"authors_sum"`` (sum of psi's outputs / (decisions - 1), no online step during the warm-up).
        psi_lr: ``init="authors"``: the SGD learning rate of the fine-tuning (the authors use their Online
            Transformer's).
        psi_steps: ``init="authors"``: SGD steps (the authors: 5).
        first_sequence: the split's first sequence's locations, for a psi trained on the authors' rack
            (``model.config.rack = "first_sequence"``, issue 16 fact 8): psi is shown their rack
            (:class:`~blrhac_rl.data.live.LiveHistory`); None for ours.
        theta_index: ``"person"`` (one theta_hat per person) or ``"step"`` (the authors' stationary ``eval_online``,
            issue 16 fact 12: ``base`` and Delta per step index of the episode; a warm start freezes step i's
            ``base`` at psi's output at the warm-up's decision of step i, or with ``init="authors"`` at the
            fine-tuned psi's mean output over the warm-up's decisions of step i).
        psi_loss: ``init="authors"``: the fine-tuning loss, ``bc_mean`` (ours) or ``authors_sum`` (their
            ``loss_fn[1]`` in train mode, issue 16 fact 13; :data:`~blrhac_rl.agents.per_person.FINETUNE_LOSSES`).

    State per batch element: a :class:`~blrhac_rl.data.live.LiveHistory` of the last K - 1 steps (K =
    ``model.config.history``; it spans episodes, like the cross-episode windows psi was trained on), ``base``,
    Delta, and whether psi still runs for that person (:attr:`live`). ``act`` reads ``object``, ``action_mask``,
    ``rack``, ``remaining`` and ``step_index``; ``learn`` (after ``env.step``) applies the online rule and
    records the step into the history.
    """

    def __init__(
        self,
        model,
        batch_size: int,
        update: str = "perceptron",
        lr: float = 1.0,
        schedule: str = "warm_start",
        seed: int = 0,
        device: str | torch.device = "cpu",
        warm_episodes: int = 1,
        init: str = "last",
        psi_lr: float = 1e-2,
        psi_steps: int = 5,
        first_sequence=None,
        theta_index: str = "person",
        psi_loss: str = "bc_mean",
    ):
        check_prior_model(model, "BLRHACAgent")
        checks.choice(schedule, "schedule", SCHEDULES)
        checks.choice(init, "init", WARM_START_INITS)
        if theta_index == "step" and init == "authors_sum":
            raise ValueError("theta_index: init='authors_sum' is the authors' switching evaluator, which keeps one "
                             "theta_hat per person; use theta_index='person'")
        super().__init__(
            model.num_objects, model.num_locations, batch_size, update=update, lr=lr, seed=seed, device=device,
            theta_index=theta_index, num_places=model.places.size,
        )
        self.schedule, self.init = schedule, init
        self.warm_episodes = checks.positive_int(warm_episodes, "warm_episodes")
        self.psi_lr = checks.learning_rate(psi_lr, "psi_lr")
        self.psi_steps = checks.integer(psi_steps, "psi_steps", low=0)
        self.psi_loss = checks.choice(psi_loss, "psi_loss", FINETUNE_LOSSES)
        self.psi = frozen_copy(model, self.device)
        self.history = psi_history(self.psi, self.batch_size, self.device, first_sequence)
        shape = (self.batch_size, self.num_objects, self.num_locations)
        self.delta = torch.zeros(self.state_shape(), dtype=torch.float32, device=self.device)  #: the online steps, summed
        self.base = torch.zeros(self.state_shape(), dtype=torch.float32, device=self.device)  #: what Delta is added to
        #: theta_index="step": psi's output at the last live decision of each step index
        self._step_prior = torch.zeros(self.state_shape(), device=self.device) if theta_index == "step" else None
        self.live = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)  #: psi runs for this person
        self.episodes = torch.zeros(self.batch_size, dtype=torch.long, device=self.device)  #: finished, per person
        self._last_prior = torch.zeros(shape, dtype=torch.float32, device=self.device)
        self._prior_sum = torch.zeros(shape, dtype=torch.float32, device=self.device)  # init="authors_sum"
        self._prior_count = torch.zeros(self.batch_size, dtype=torch.float32, device=self.device)
        self._warm: list[TensorDict] = []  # init="authors": the warm-up decisions (window + correction), each (B,)
        self._window: TensorDict | None = None

    # ------------------------------------------------------------------ people
    def new_person(self, mask: torch.Tensor | None = None) -> None:
        rows = self._rows(mask)
        bool_mask = torch.zeros(self.batch_size, dtype=torch.bool, device=self.device)
        bool_mask[rows] = True
        self.history.clear(bool_mask)
        for name in ("delta", "base", "episodes", "_prior_sum", "_prior_count", "_step_prior"):
            if getattr(self, name) is None:
                continue
            state = getattr(self, name).clone()  # a new tensor: estimates already handed out stay as they were
            state[rows] = 0
            setattr(self, name, state)
        self.live = self.live | bool_mask
        for step in self._warm:
            step.set("weight", step.get("weight") & ~bool_mask)

    def end_episode(self) -> None:
        """The same people start another episode; their history stays visible to psi across episodes. A
        ``warm_start`` person whose warm-up just ended gets their frozen ``base``; psi stops running for them."""
        self.history.new_episode()
        self.episodes = self.episodes + 1
        if self.schedule != "warm_start":
            return
        ending = self.live & (self.episodes >= self.warm_episodes)
        if not bool(ending.any()):
            return
        if self.init == "authors":
            base = self._authors_base()
        elif self.init == "authors_sum":
            base = self._prior_sum / (self._prior_count - 1).clamp_min(1).view(-1, 1, 1)
        else:
            base = self._last_prior if self._step_prior is None else self._step_prior
        self.base = torch.where(ending.view(-1, *[1] * (base.dim() - 1)), base, self.base)
        self.live = self.live & ~ending
        if not bool(self.live.any()):
            self._warm = []

    @torch.no_grad()
    def _authors_base(self) -> torch.Tensor:
        """The authors' warm-start estimate: psi fine-tuned per person on the warm-up, its mean output there."""
        if not self._warm:
            return self._last_prior if self._step_prior is None else self._step_prior
        data = torch.stack(self._warm, dim=1)
        models = PersonModels(self.psi, self.batch_size, self.device)
        with torch.enable_grad():
            models.fine_tune(data, self.psi_steps, self.psi_lr, loss=self.psi_loss, dropout_generator=self.dropout_generator)
        _, theta = models(data)
        w = data.get("weight").to(theta.dtype).view(*data.shape, 1, 1)
        mean = (theta * w).sum(1) / w.sum(1).clamp_min(1.0)
        if self.theta_index == "person":
            return mean
        # their pref_recon[i]: the mean over the buffered decisions of step i (one per warm-up episode)
        step = data.get(keys.STEP_INDEX).long().clamp(0, self.num_places - 1)
        at = torch.nn.functional.one_hot(step, self.num_places).to(theta.dtype) * w.view(*data.shape, 1)
        count = at.sum(1)  # (B, S)
        per_step = torch.einsum("bts,btol->bsol", at, theta) / count.clamp_min(1.0).view(*count.shape, 1, 1)
        return torch.where((count > 0).view(*count.shape, 1, 1), per_step, mean.unsqueeze(1))

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, object]:
        """Delta, ``prior`` (what Delta is added to: theta_hat = prior + Delta; psi's last output while psi still
        runs for the person), ``live``, ``episodes``, the history window and the decision count."""
        if self.init != "last" or self.theta_index != "person":
            raise NotImplementedError("state_dict: init='last' and theta_index='person' only (the others keep the "
                                      "warm-up's sums or one estimate per step)")
        prior = torch.where(self.live.view(-1, 1, 1), self._last_prior, self.base)
        return {
            **super().state_dict(), "delta": self.delta, "prior": prior, "live": self.live,
            "episodes": self.episodes, "history": self.history.state_dict(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        if self.init != "last" or self.theta_index != "person":
            raise NotImplementedError("load_state_dict: init='last' and theta_index='person' only")
        shape = self.delta.shape
        matrices = {}
        for name in ("delta", "prior"):
            value = torch.as_tensor(state[name], dtype=torch.float32, device=self.device)
            if value.shape != shape or not bool(torch.isfinite(value).all()):
                raise ValueError(f"{name}: expected finite values of shape {tuple(shape)}")
            matrices[name] = value.clone()
        live = torch.as_tensor(state["live"], device=self.device)
        episodes = torch.as_tensor(state["episodes"], device=self.device)
        if live.shape != (self.batch_size,) or episodes.shape != (self.batch_size,):
            raise ValueError(f"live, episodes: expected shape ({self.batch_size},)")
        self.history.load_state_dict(state["history"])
        super().load_state_dict(state)
        self.live, self.episodes = live.to(torch.bool).clone(), episodes.to(torch.long).clone()
        mask = self.live.view(-1, 1, 1)
        self.delta = matrices["delta"]
        self._last_prior = torch.where(mask, matrices["prior"], 0.0)
        self.base = torch.where(mask, 0.0, matrices["prior"])
        self._window = None

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def prior(self, tensordict: TensorDictBase) -> torch.Tensor:
        """psi(history) (B, O, L) for the current decision of ``tensordict`` (the env observation)."""
        window = self.history.window(tensordict)
        self._window = window
        return self.psi(window).get(keys.THETA_HAT)

    def psi_call(self, observation: TensorDictBase):
        window = self.history.window(observation)
        return lambda: self.psi(window)

    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        slot = self.slot(tensordict)
        delta = self.at(self.delta, slot)
        if self.schedule == "every_step":
            self.psi_calls += 1
            return self.prior(tensordict) + delta
        if not bool(self.live.any()):
            return self.at(self.base, slot) + delta
        self.psi_calls += 1
        prior = self.prior(tensordict)
        self._last_prior = prior
        live = self.live.view(-1, 1, 1)
        if self.schedule == "once":
            spread = prior.unsqueeze(1) if self.theta_index == "step" else prior  # every step's base
            self.base = torch.where(live.view(-1, *[1] * (self.base.dim() - 1)), spread, self.base)
            self.live = torch.zeros_like(self.live)
            return self.at(self.base, slot) + delta
        if self._step_prior is not None:
            step_prior = self._step_prior.clone()  # a new tensor: estimates already handed out stay as they were
            step_prior[slot] = torch.where(live, prior, step_prior[slot])
            self._step_prior = step_prior
        if self.init == "authors_sum":
            counted = self.live & (tensordict.get(keys.ACTION_MASK).sum(-1) >= 2).to(self.device)
            self._prior_sum = self._prior_sum + torch.where(counted.view(-1, 1, 1), prior, 0.0)
            self._prior_count = self._prior_count + counted.float()
        during = prior if self.init != "last" else prior + delta
        return torch.where(live, during, self.at(self.base, slot) + delta)

    # ------------------------------------------------------------------ learning
    def apply_step(self, step: torch.Tensor) -> None:
        self.delta = self.minus_step(self.delta, step)

    def apply_row_step(self, obj: torch.Tensor, row_step: torch.Tensor) -> None:
        self.delta = self.minus_row_step(self.delta, obj, row_step)

    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """The online rule's step (see :class:`~blrhac_rl.agents.base.OnlineAgent`), then the step is appended to
        the history: the observation it was decided on (``tensordict``'s root) and the person's correction."""
        correction = correction_of(tensordict)
        warming = self.live.clone() if self.init == "authors_sum" and self.schedule == "warm_start" else None
        metrics = super().learn(tensordict)
        if warming is not None and bool(warming.any()):  # the authors' switching evaluator: no step in the warm-up
            self.delta = torch.where(warming.view(-1, 1, 1), 0.0, self.delta)
        if self.init == "authors" and self.schedule == "warm_start" and self._window is not None and bool(self.live.any()):
            sample = self._window.select(*self.psi.in_keys)
            if self.theta_index == "step":
                sample.set(keys.STEP_INDEX, tensordict.get(keys.STEP_INDEX).to(self.device).long())
            sample.set(keys.CORRECTION, correction.to(self.device).long())
            sample.set("weight", self.live.clone())
            self._warm.append(sample)
        self._window = None
        self.history.record(tensordict, correction)
        return metrics
