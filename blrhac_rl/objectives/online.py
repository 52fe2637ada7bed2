"""Online update rules for theta_hat, written as torchrl ``LossModule``s over theta_hat alone.

The online agents (paper Sec. "Bootstrapping Shallow Linear Models for Fast, Online Adaptation") adapt their
estimate theta_hat (B, O, L) from each correction a_c with one step of plain SGD,
``theta_hat <- theta_hat - alpha * grad``. Each rule is a loss whose gradient with respect to theta_hat *is* the
rule's update direction, so the same autograd path serves every rule and every agent built on top of
theta_hat (a linear learner, or BLR-HAC's theta_hat = psi(history) + Delta, whose Delta gets the same gradient).

The losses own no parameters: theta_hat arrives in the tensordict. ``loss_online`` is *summed* over the batch, so
the gradient of batch element b is exactly b's own update, independent of the batch size.

Learning rate: :func:`sgd_step` accepts ``lr >= 0``; ``lr == 0`` is a legitimate frozen learner (it returns
theta_hat unchanged, exactly) and negative or non-finite rates raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from .. import checks, keys
from ..registry import Registry


class OnlineLoss(LossModule):
    """Shared key handling and input checks of the online rules; subclasses define :meth:`per_element`.

    Reads ``theta_hat`` (B, O, L), ``object`` (B,), ``action_mask`` (B, L), ``action`` (B,) (the agent's a_r) and
    ``("next", "correction")`` (B,) (a_c); writes ``loss_online`` (summed over B) and ``accuracy`` (share of
    a_r == a_c). All key names can be remapped with :meth:`set_keys`.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (``set_keys(theta_hat=..., correction=...)``)."""

        theta_hat: NestedKey = keys.THETA_HAT
        object: NestedKey = keys.OBJECT
        action_mask: NestedKey = keys.ACTION_MASK
        action: NestedKey = keys.ACTION
        correction: NestedKey = ("next", keys.CORRECTION)

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_online", "accuracy"]

    @property
    def in_keys(self) -> list[NestedKey]:
        tk = self.tensor_keys
        return [tk.theta_hat, tk.object, tk.action_mask, tk.action, tk.correction]

    def read(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """theta_hat, object, action_mask, action, correction from ``tensordict``, shape-checked."""
        tk = self.tensor_keys
        values = [tensordict.get(key, None) for key in self.in_keys]
        missing = [key for key, value in zip(self.in_keys, values) if value is None]
        if missing:
            raise KeyError(f"{type(self).__name__}: tensordict lacks {missing} (remap key names with set_keys)")
        theta, obj, mask, action, corr = values
        if theta.dim() != 3:
            raise ValueError(f"{tk.theta_hat}: expected shape (B, O, L), got {tuple(theta.shape)}")
        b, o, l = theta.shape
        for name, value, shape in ((tk.object, obj, (b,)), (tk.action, action, (b,)), (tk.correction, corr, (b,))):
            if value.shape != shape or value.is_floating_point():
                raise ValueError(f"{name}: expected integer tensor of shape {shape}, got {tuple(value.shape)}")
        if mask.shape != (b, l) or mask.dtype != torch.bool:
            raise ValueError(f"{tk.action_mask}: expected bool tensor of shape {(b, l)}, got {tuple(mask.shape)}")
        # One combined range check (one host sync) on the hot path; the message is worked out only on failure.
        if bool(((corr < 0) | (corr >= l) | (action < 0) | (action >= l) | (obj < 0) | (obj >= o)).any()):
            if bool(((corr < 0) | (corr >= l)).any()):
                raise ValueError(
                    f"{tk.correction}: expected locations in [0, {l}) (read it after env.step, not after reset)"
                )
            if bool(((action < 0) | (action >= l)).any()):
                raise ValueError(f"{tk.action}: expected locations in [0, {l})")
            raise ValueError(f"{tk.object}: expected object types in [0, {o})")
        return theta, obj, mask, action, corr

    def per_element(self, theta, obj, mask, action, corr) -> torch.Tensor:
        """The loss of each batch element (B,), differentiable in theta."""
        raise NotImplementedError

    @staticmethod
    def analytic_flops(num_vacant: int) -> int:
        """Elementwise FLOPs of one update computed sparsely, per person (see ``evaluation.compute``)."""
        raise NotImplementedError

    def row_gradient(self, theta, obj, mask, action, corr) -> torch.Tensor:
        """The loss's gradient in closed form. It is zero outside row a_h of each theta_hat, so only that row
        (B, L) is returned: an agent's update then touches L entries, with no autograd graph. Tests check it
        equals autograd's gradient of :meth:`forward`."""
        raise NotImplementedError

    def gradient(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """(a_h (B,), row gradient (B, L)) of the rule at the tensordict's theta_hat, from :meth:`row_gradient`."""
        theta, obj, mask, action, corr = self.read(tensordict)
        return obj, self.row_gradient(theta, obj, mask, action, corr)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        theta, obj, mask, action, corr = self.read(tensordict)
        loss = self.per_element(theta, obj, mask, action, corr)
        return TensorDict(
            {"loss_online": loss.sum(), "accuracy": (action == corr).float().mean().detach()},
            batch_size=[],
        )


class PerceptronLoss(OnlineLoss):
    """The paper's rule: theta_hat <- theta_hat - alpha (phi_h(a_h) phi_r(a_r)^T - phi_h(a_h) phi_r(a_c)^T).

    loss = theta_hat[a_h, a_r] - theta_hat[a_h, a_c], whose gradient is that outer-product difference: +1 at the
    agent's location, -1 at the corrected one, exactly 0 everywhere when a_r == a_c.
    """

    @staticmethod
    def analytic_flops(num_vacant: int) -> int:
        """2: theta[a_h, a_r] -= alpha; theta[a_h, a_c] += alpha (the +-1 one-hot products are free)."""
        return 2

    def per_element(self, theta, obj, mask, action, corr) -> torch.Tensor:
        rows = torch.arange(theta.shape[0], device=theta.device)
        return theta[rows, obj, action] - theta[rows, obj, corr]

    def row_gradient(self, theta, obj, mask, action, corr) -> torch.Tensor:
        l = theta.shape[2]
        return (F.one_hot(action, l) - F.one_hot(corr, l)).to(theta.dtype)


class LogisticLoss(OnlineLoss):
    """Online logistic (softmax) regression: loss = -log softmax(theta_hat[a_h] over vacant locations)[a_c].

    Gradient = phi_h(a_h) (E_softmax[phi_r] - phi_r(a_c))^T on the vacant locations of the row a_h, 0 elsewhere.
    The agent's action does not enter the loss (only the ``accuracy`` metric).
    """

    @staticmethod
    def analytic_flops(num_vacant: int) -> int:
        """6 V over the V vacant locations of row a_h: V to subtract the row max, V exponentials, V - 1 adds for
        the normaliser, V divisions, 1 subtraction of phi_r(a_c), V multiplies by alpha, V adds into theta_hat
        (comparisons for the max are not counted)."""
        return 6 * num_vacant

    def per_element(self, theta, obj, mask, action, corr) -> torch.Tensor:
        rows = torch.arange(theta.shape[0], device=theta.device)
        if not bool(mask[rows, corr].all()):
            raise ValueError(f"{self.tensor_keys.correction}: a corrected location is not vacant in action_mask")
        logits = theta[rows, obj].masked_fill(~mask, -torch.inf)
        # logsumexp rather than log_softmax: same value, and far cheaper on small rows on a multi-threaded CPU.
        return torch.logsumexp(logits, dim=-1) - logits[rows, corr]

    def row_gradient(self, theta, obj, mask, action, corr) -> torch.Tensor:
        rows = torch.arange(theta.shape[0], device=theta.device)
        if not bool(mask[rows, corr].all()):
            raise ValueError(f"{self.tensor_keys.correction}: a corrected location is not vacant in action_mask")
        logits = theta[rows, obj].masked_fill(~mask, -torch.inf)
        probs = (logits - logits.amax(dim=-1, keepdim=True)).exp()
        grad = probs / probs.sum(dim=-1, keepdim=True)
        grad[rows, corr] -= 1.0
        return grad


class LaplaceLoss(LogisticLoss):
    """The softmax likelihood of :class:`LogisticLoss` for a Gaussian posterior over each row theta[a_h]: a
    diagonal online Laplace (assumed-density) update. With posterior precision P (B, O, L), a correction moves
    row a_h by one Newton step under the updated precision,

        P[a_h] <- P[a_h] + h,    mean[a_h] <- mean[a_h] - g / P[a_h],

    with g the loss's gradient (:meth:`row_gradient`) and h the diagonal of its Hessian (:meth:`row_curvature`:
    p (1 - p) on the vacant locations, 0 elsewhere). Diagonal, not L x L: the state stays O x L per person like
    BLR-HAC's, a correction costs O(V) (a full row covariance would cost O(L^2) per correction and O(O L^2) of
    memory per person), and the softmax Hessian's off-diagonal terms -p_i p_j are small next to its diagonal
    when one location dominates, which is when asking is decided. The agent (:class:`~blrhac_rl.agents.bayes.BayesAgent`)
    applies the step; as a rule alone, ``sgd_step`` with this loss is the logistic rule.
    """

    @staticmethod
    def analytic_flops(num_vacant: int) -> int:
        """The logistic rule's 6 V, then 2 V for h = p (1 - p), V to add it to the precision and V to divide the
        gradient by it (the learning rate is 1: no multiply)."""
        return 9 * num_vacant

    def row_curvature(self, theta, obj, mask) -> torch.Tensor:
        """The diagonal of the loss's Hessian in row a_h (B, L): p (1 - p) on the vacant locations, 0 elsewhere
        (whatever the correction: the softmax's curvature does not depend on the label). Tests check it against
        autograd's Hessian."""
        rows = torch.arange(theta.shape[0], device=theta.device)
        logits = theta[rows, obj].masked_fill(~mask, -torch.inf)
        probs = (logits - logits.amax(dim=-1, keepdim=True)).exp()
        probs = probs / probs.sum(dim=-1, keepdim=True)
        return probs * (1.0 - probs)


#: Online update rules by name. A new rule is one :class:`OnlineLoss` subclass with ``per_element`` (the loss,
#: for autograd) and ``row_gradient`` (its closed form, what agents apply), optionally its ``Settings`` (the
#: constructor's keyword arguments; ``registry``'s module doc), plus its entry here. Tests check every entry's
#: ``row_gradient`` against autograd.
UPDATE_RULES: Registry[type[OnlineLoss]] = Registry("update rule")
UPDATE_RULES.register("perceptron", PerceptronLoss)
UPDATE_RULES.register("logistic", LogisticLoss)
UPDATE_RULES.register("laplace", LaplaceLoss)


def make_online_loss(name: str) -> OnlineLoss:
    """The online rule ``name`` (a name or spec, see :data:`UPDATE_RULES`)."""
    return UPDATE_RULES.build(UPDATE_RULES.spec(name, "update"))


def online_grad(loss_module: OnlineLoss, tensordict: TensorDictBase) -> tuple[torch.Tensor, TensorDict]:
    """Gradient of ``loss_online`` with respect to theta_hat (B, O, L), plus the loss's detached metrics.

    theta_hat is detached into a fresh leaf, so the input tensordict and its tensors are left untouched, and
    the gradient is taken even when the caller runs under ``torch.no_grad()``.
    """
    key = loss_module.tensor_keys.theta_hat
    leaf = tensordict.get(key).detach().requires_grad_(True)
    td = tensordict.copy()
    with torch.enable_grad():
        # The loss sees a view of the leaf, not the leaf itself: FlopCounterMode's module hooks refuse
        # autograd.grad through a leaf that is a module input.
        td.set(key, leaf.view_as(leaf))
        out = loss_module(td)
        (grad,) = torch.autograd.grad(out["loss_online"], leaf)
    return grad, out.detach()


def sgd_step(loss_module: OnlineLoss, tensordict: TensorDictBase, lr: float) -> tuple[torch.Tensor, TensorDict]:
    """One SGD step: returns (theta_hat - lr * grad, metrics) without modifying the input.

    metrics holds the loss's outputs plus ``update_norm``, the mean over the batch of the Frobenius norm of the
    applied step lr * grad.
    """
    lr = checks.learning_rate(lr)
    grad, metrics = online_grad(loss_module, tensordict)
    step = lr * grad
    new = tensordict.get(loss_module.tensor_keys.theta_hat).detach() - step
    metrics.set("update_norm", step.flatten(1).norm(dim=1).mean())
    return new, metrics
