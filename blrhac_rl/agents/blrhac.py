"""BLR-HAC: a frozen pretrained prior psi bootstraps a shallow linear learner (paper Sec. "Bootstrapping Shallow
Linear Models for Fast, Online Adaptation").

The pretrained ``prior``-head model M = head(psi(phi(history))) maps the person's last K steps to an estimate
theta_hat (B, O, L) of their preference; the agent acts greedily with the bilinear policy on that estimate and
adapts it online with the paper's rule after every correction,
``theta_hat <- theta_hat - alpha (phi_h(a_h) phi_r(a_r)^T - phi_h(a_h) phi_r(a_c)^T)`` (or the online logistic
rule). psi itself is never trained at test time. Two schedules:

* ``every_step`` (default): psi is re-run on the live history at every decision and the online updates
  accumulate in an additive correction Delta: ``theta_hat_t = psi(history_t) + Delta_t``. Because theta_hat is
  linear in Delta, the online rule's gradient with respect to Delta is its gradient with respect to theta_hat, so
  :meth:`apply_step` subtracts ``lr * grad`` from Delta.
* ``once``: psi initialises theta_hat from the history at the person's first decision (after
  :meth:`~blrhac_rl.agents.base.Agent.begin` / :meth:`new_person`) and is not called again; from then on theta_hat
  is a plain online linear learner. Cheapest per decision (no network in the loop).
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase

from .. import keys
from ..data.live import LiveHistory
from .base import OnlineAgent

SCHEDULES = ("every_step", "once")


def check_prior_model(model, who: str) -> None:
    """Refuse anything but a :class:`~blrhac_rl.modules.model.PreferenceModel` with the ``prior`` head."""
    config = getattr(model, "config", None)
    if not isinstance(model, torch.nn.Module) or config is None or not hasattr(model, "num_objects"):
        raise TypeError(
            f"{who}: expected a PreferenceModel (blrhac_rl.modules.make_model / checkpoint.load_model), "
            f"got {type(model).__name__}"
        )
    if config.head != "prior" or not getattr(model, "produces_theta", False):
        raise ValueError(
            f"{who}: expected a model with head='prior' (it must emit theta_hat to act and adapt with), "
            f"got head={config.head!r} (backbone={config.backbone!r})"
        )


def frozen_copy(model: torch.nn.Module, device) -> torch.nn.Module:
    """A deep copy of ``model`` on ``device``, in eval mode, every parameter with ``requires_grad=False``.

    The caller's model is left as it was (mode and ``requires_grad`` included).
    """
    frozen = copy.deepcopy(model).to(device).eval()
    frozen.requires_grad_(False)
    return frozen


def correction_of(tensordict: TensorDictBase) -> torch.Tensor:
    """``("next", "correction")`` of a tensordict after ``env.step``, with a clear error when absent."""
    key = ("next", keys.CORRECTION)
    if key not in tensordict.keys(include_nested=True):
        raise KeyError(f"learn: tensordict lacks {key}; call learn on the output of env.step")
    return tensordict.get(key)


class BLRHACAgent(OnlineAgent):
    """theta_hat = psi(history) + Delta (``every_step``) or psi's first estimate moved online (``once``).

    Args:
        model: the pretrained ``prior``-head :class:`~blrhac_rl.modules.model.PreferenceModel` (psi); the paper's
            is the causal transformer, but any backbone with the prior head works. The agent keeps a frozen
            deep copy (eval mode, ``requires_grad=False``) as :attr:`psi`; it never changes.
        batch_size: B, one person per batch element.
        update: the online rule, ``"perceptron"`` (the paper's) or ``"logistic"``.
        lr: alpha >= 0 (0 keeps theta_hat at psi's output: ``every_step`` then acts with psi(history) exactly,
            ``once`` with psi's first estimate exactly).
        schedule: ``"every_step"`` or ``"once"`` (see the module doc).
        seed: seeds the tie-breaking stream.
        device: where psi, the history and the estimates live.

    State per batch element: a :class:`~blrhac_rl.data.live.LiveHistory` of the last K - 1 steps (K =
    ``model.config.history``; it spans episodes, like the cross-episode windows psi was trained on) and Delta
    (``every_step``) or theta_hat (``once``). ``act`` reads ``object``, ``action_mask``, ``rack``, ``remaining``
    and ``step_index``; ``learn`` (after ``env.step``) applies the online rule and records the step into the
    history.
    """

    def __init__(
        self,
        model,
        batch_size: int,
        update: str = "perceptron",
        lr: float = 1.0,
        schedule: str = "every_step",
        seed: int = 0,
        device: str | torch.device = "cpu",
    ):
        check_prior_model(model, "BLRHACAgent")
        if not isinstance(schedule, str) or schedule not in SCHEDULES:
            raise ValueError(f"schedule: expected one of {list(SCHEDULES)}, got {schedule!r}")
        super().__init__(
            model.num_objects, model.num_locations, batch_size, update=update, lr=lr, seed=seed, device=device
        )
        self.schedule = schedule
        self.psi = frozen_copy(model, self.device)
        self.history = LiveHistory(
            self.batch_size, self.psi.config.history, self.num_objects, self.num_locations, device=self.device
        )
        shape = (self.batch_size, self.num_objects, self.num_locations)
        self.delta = torch.zeros(shape, dtype=torch.float32, device=self.device)  #: every_step: online correction
        self.theta_hat = torch.zeros(shape, dtype=torch.float32, device=self.device)  #: once: the estimate
        self._fresh = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)  #: once: psi not run yet

    # ------------------------------------------------------------------ people
    def new_person(self, mask: torch.Tensor | None = None) -> None:
        rows = self._rows(mask)
        bool_mask = torch.zeros(self.batch_size, dtype=torch.bool, device=self.device)
        bool_mask[rows] = True
        self.history.clear(bool_mask)
        self.delta = self.delta.clone()
        self.delta[rows] = 0.0
        self.theta_hat = self.theta_hat.clone()
        self.theta_hat[rows] = 0.0
        self._fresh = self._fresh.clone()
        self._fresh[rows] = True

    def end_episode(self) -> None:
        """The same people start another episode; their history stays visible to psi across episodes."""
        self.history.new_episode()

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def prior(self, tensordict: TensorDictBase) -> torch.Tensor:
        """psi(history) (B, O, L) for the current decision of ``tensordict`` (the env observation)."""
        window = self.history.window(tensordict)
        return self.psi(window).get(keys.THETA_HAT)

    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        if self.schedule == "every_step":
            return self.prior(tensordict) + self.delta
        if bool(self._fresh.any()):
            fresh = self._fresh.view(-1, 1, 1)
            self.theta_hat = torch.where(fresh, self.prior(tensordict), self.theta_hat)
            self._fresh = torch.zeros_like(self._fresh)
        return self.theta_hat

    # ------------------------------------------------------------------ learning
    def apply_step(self, step: torch.Tensor) -> None:
        if self.schedule == "every_step":
            self.delta = self.delta - step
        else:
            self.theta_hat = self.theta_hat - step

    def apply_row_step(self, obj: torch.Tensor, row_step: torch.Tensor) -> None:
        rows = torch.arange(self.batch_size, device=row_step.device)
        name = "delta" if self.schedule == "every_step" else "theta_hat"
        state = getattr(self, name).clone()  # a new tensor: estimates already handed out stay as they were
        state[rows, obj] -= row_step
        setattr(self, name, state)

    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """The online rule's step (see :class:`~blrhac_rl.agents.base.OnlineAgent`), then the step is appended to
        the history: the observation it was decided on (``tensordict``'s root) and the person's correction."""
        correction = correction_of(tensordict)
        metrics = super().learn(tensordict)
        self.history.record(tensordict, correction)
        return metrics
