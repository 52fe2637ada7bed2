"""The bilinear theta-policy: logits over locations are theta_hat[a_h, :], occupied locations masked out.

This is pi(a_r | a_h, s) = softmax over vacant l of phi_h(a_h)^T theta_hat phi_r(l) with one-hot phi, the
policy both the pretrained ``prior`` head and the online agents act with.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModuleBase

from .. import keys


def bilinear_logits(theta_hat: torch.Tensor, obj: torch.Tensor, action_mask: torch.Tensor) -> torch.Tensor:
    """theta_hat (B, O, L), obj (B,), action_mask (B, L) -> logits (B, L) with -inf on occupied locations."""
    # gather + where rather than advanced indexing and masked_fill(~mask): fewer ops on the batch-1 hot path.
    index = obj.view(-1, 1, 1).expand(-1, 1, theta_hat.shape[-1])
    return torch.where(action_mask, theta_hat.gather(1, index).squeeze(1), -torch.inf)


def greedy_action(
    logits: torch.Tensor, generator: torch.Generator | None = None, random_ties: bool = True
) -> torch.Tensor:
    """argmax over locations, ties broken uniformly at random (an all-zero theta_hat picks uniformly)."""
    if not random_ties:
        return logits.argmax(dim=-1)
    best = logits.amax(dim=-1, keepdim=True)
    noise = torch.rand(logits.shape, generator=generator, device=logits.device)
    # Only the maxima keep their noise; a decision always has a vacant (finite) location, so a maximum is finite.
    return torch.where(logits == best, noise, -1.0).argmax(dim=-1)


class BilinearPolicy(TensorDictModuleBase):
    """Reads ``theta_hat``, ``object``, ``action_mask``; writes ``logits`` and the greedy ``action``."""

    def __init__(
        self,
        theta_key: str = keys.THETA_HAT,
        object_key: str = keys.OBJECT,
        mask_key: str = keys.ACTION_MASK,
        logits_key: str = keys.LOGITS,
        action_key: str = keys.ACTION,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        self.in_keys = [theta_key, object_key, mask_key]
        self.out_keys = [logits_key, action_key]
        self.generator = generator

    def forward(self, tensordict):
        theta_key, object_key, mask_key = self.in_keys
        logits = bilinear_logits(tensordict.get(theta_key), tensordict.get(object_key), tensordict.get(mask_key))
        tensordict.set(self.out_keys[0], logits)
        tensordict.set(self.out_keys[1], greedy_action(logits, self.generator))
        return tensordict
