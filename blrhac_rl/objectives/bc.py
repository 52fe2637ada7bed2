"""Behaviour cloning of the person's corrections (paper Alg. 3, "Learning Priors for Online Linear Regression").

:class:`BCLoss` runs the model on a batch of history windows and takes the cross-entropy between the masked
location logits and the corrected location a_c: ``loss_bc = mean_b -log softmax(logits_b)[a_c_b]``. With the
``prior`` head the logits are ``theta_hat[a_h, :]``, so this is the paper's ``p(a_c) log q(a_r)`` with
``q(a_r) = phi_h(a_h) M(s, a_h, k) phi_r(A_r)``.

The per-decision term is :func:`bc_nll`, which the Online Transformer baseline
(:mod:`blrhac_rl.agents.online_transformer`) fine-tunes with too.

Occupied locations carry -inf logits. Their probability is exactly 0, they add nothing to the loss and get a
zero gradient; a label on an occupied location (which would make the loss infinite) is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule

from .. import keys
from ..registry import Registry
from .authors_future import AUTHORS_THETA_LOSS, AuthorsFutureLoss
from .marginal import MarginalLikelihoodLoss


def bc_nll(logits: torch.Tensor, correction: torch.Tensor) -> torch.Tensor:
    """Per-decision BC loss ``-log softmax(logits)[a_c]`` of shape ``logits.shape[:-1]``.

    The one definition shared by :class:`BCLoss` and the Online Transformer's per-person fine-tuning. It does no
    validation (no data-dependent Python checks), so it runs under ``torch.func.vmap``/``grad``; callers check
    the labels (``correction`` integer, in range, on a vacant location) themselves.
    """
    return -torch.log_softmax(logits, dim=-1).gather(-1, correction.unsqueeze(-1)).squeeze(-1)


class BCLoss(LossModule):
    """Cross-entropy behaviour cloning over masked location logits.

    Args:
        model: the module that writes the logits (e.g. :func:`blrhac_rl.modules.make_model`); it is run on a
            shallow copy of each batch, so the input tensordict is left as it was. ``None``: read logits
            already present in the batch.

    Reads ``logits`` (B, L) (written by the model), ``correction`` (B,) (a_c) and ``action_mask`` (B, L);
    writes ``loss_bc`` (mean over B of :meth:`decision_loss`, what training minimises), and detached metrics
    ``accuracy`` (share of argmax == a_c), ``entropy`` (mean entropy of the policy over the vacant locations,
    nats) and ``nll`` (the plain BC cross-entropy, so variants of BC compare on it; BC's own ``loss_bc``). Remap
    any key with :meth:`set_keys` (``loss.set_keys(logits="my_logits", correction="label")``). A variant of BC
    (``bc_smooth``) overrides :meth:`decision_loss` alone.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys."""

        logits: NestedKey = keys.LOGITS
        correction: NestedKey = keys.CORRECTION
        action_mask: NestedKey = keys.ACTION_MASK

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_bc", "accuracy", "entropy", "nll"]

    def __init__(self, model: TensorDictModuleBase | None):
        super().__init__()
        self.model = model

    @property
    def in_keys(self) -> list[NestedKey]:
        tk = self.tensor_keys
        model_in = list(getattr(self.model, "in_keys", [])) if self.model is not None else [tk.logits]
        return model_in + [k for k in (tk.correction, tk.action_mask) if k not in model_in]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        tk = self.tensor_keys
        td = self.model(tensordict.copy()) if self.model is not None else tensordict
        logits, corr, mask = (td.get(key, None) for key in (tk.logits, tk.correction, tk.action_mask))
        if logits is None or corr is None or mask is None:
            missing = [k for k, v in ((tk.logits, logits), (tk.correction, corr), (tk.action_mask, mask)) if v is None]
            written = list(getattr(self.model, "out_keys", []))
            raise KeyError(
                f"BCLoss: no {missing} in the batch (the model writes {written}); remap key names with set_keys"
            )
        num_locations = mask.shape[-1]  # an unmasked head may have outputs beyond them (ModelConfig.head_outputs)
        if corr.shape != logits.shape[:-1] or corr.is_floating_point():
            raise ValueError(
                f"{tk.correction}: expected integer labels of shape {tuple(logits.shape[:-1])}, got {tuple(corr.shape)}"
            )
        corr = corr.long()
        # One host sync on the hot path on CPU; which check failed is worked out only on failure. On a GPU the
        # check is asynchronous (a failing label stops the run at the next sync), so a step never waits for it.
        in_range = (corr >= 0) & (corr < num_locations)
        vacant = mask.gather(-1, corr.clamp(0, num_locations - 1).unsqueeze(-1)).squeeze(-1)
        if logits.is_cuda:
            torch._assert_async((in_range & vacant).all(), f"{tk.correction}: out of range or on an occupied location")
        elif not bool((in_range & vacant).all()):
            if not bool(in_range.all()):
                raise ValueError(f"{tk.correction}: expected locations in [0, {num_locations})")
            raise ValueError(f"{tk.correction}: a corrected location is occupied in {tk.action_mask}")
        log_p = torch.log_softmax(logits, dim=-1)
        loss = self.decision_loss(log_p, corr, mask)
        with torch.no_grad():
            log_p = log_p.detach()
            nll = -log_p.gather(-1, corr.unsqueeze(-1)).squeeze(-1)
            if logits.shape[-1] > num_locations:  # the outputs that name no location count like vacant ones
                mask = torch.cat([mask, mask.new_ones(*mask.shape[:-1], logits.shape[-1] - num_locations)], -1)
            entropy = -(log_p.exp() * log_p.masked_fill(~mask, 0.0)).sum(-1)
            accuracy = (logits.argmax(-1) == corr).float()
        return TensorDict(
            {"loss_bc": loss.mean(), "accuracy": accuracy.mean(), "entropy": entropy.mean(), "nll": nll.mean()},
            batch_size=[],
        )

    def decision_loss(self, log_p: torch.Tensor, correction: torch.Tensor, vacant: torch.Tensor) -> torch.Tensor:
        """Each decision's loss (B,) from the policy's log-probabilities ``log_p`` (B, N: the L locations, then
        any outputs beyond them), the corrected locations (B,) and the vacant ones (B, L): BC's is
        ``-log_p[a_c]`` (:func:`bc_nll`'s numbers)."""
        return -log_p.gather(-1, correction.unsqueeze(-1)).squeeze(-1)


#: Pretraining losses by name, so an ablation swaps them by config (``loss=...``). An entry is a ``LossModule``
#: class taking the model (and its ``Settings``, when it has any: ``registry``'s module doc) whose forward returns
#: ``loss_bc`` (what training minimises) and its metrics (the loop logs them all under ``train/``); ``fits(head)``
#: (optional) says which heads it can train; ``reads_future`` asks the replay buffer for the episode's rest.
BC_LOSSES: Registry[type[LossModule]] = Registry("pretraining loss")
BC_LOSSES.register("bc", BCLoss)
BC_LOSSES.register("marginal", MarginalLikelihoodLoss)
BC_LOSSES.register(AUTHORS_THETA_LOSS, AuthorsFutureLoss)


def make_bc_loss(name: str, model: TensorDictModuleBase | None, **kwargs) -> LossModule:
    """The pretraining loss ``name`` (a name or spec, see :data:`BC_LOSSES`) around ``model``."""
    return BC_LOSSES.build(BC_LOSSES.spec(name, "loss"), model, **kwargs)


def loss_fits(loss: str, head: str) -> bool:
    """Whether the pretraining loss ``loss`` can train a model with ``head`` (its ``fits``; any head without one)."""
    fits = getattr(BC_LOSSES[loss], "fits", None)
    return fits is None or bool(fits(head))
