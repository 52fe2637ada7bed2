"""The authors' pretraining loss of the theta head (issue 16, fact 14), as their ``trainers.py`` computes it.

Their ``SequenceTrainer.train_step`` (``policy == 'IRL'``) scores the theta_hat psi outputs at a window's decision
not only against that decision's correction but against the corrections of the episode's later decisions too:
offset k (0 .. N - 2) takes the theta_hat row of the object placed k steps later and its correction, through
``nn.CrossEntropyLoss(reduction='sum')`` over all L locations (no vacancy mask). Their ``get_batch`` marks a
sample of offset k as past the episode when its step + k reaches the episode's last step, so the last decision
is never a target, and a window at the last step adds nothing. Each offset's sum over the samples inside is
divided by the number of samples past (an offset with none is skipped), and the total by N - 1::

    loss = 1 / (N - 1) * sum_k [n_k > 0] * sum_{b: s_b + k <= N - 2} CE(theta_hat_b[o_{b,k}], c_{b,k}) / n_k
    n_k = #{b: s_b + k >= N - 1}

So psi learns a theta_hat that predicts the rest of the episode, with the unmasked loss their online fine-tuning
(``adapt.finetune_loss=authors_sum``, fact 13) continues. The normaliser n_k is a count over the whole batch,
which is why a run with micro-batches or several ranks is refused (each would see part of it).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from .. import keys
from ..modules.heads import HEADS

#: its name in the pretraining-loss registry (``loss=authors_future``, ``objectives.bc.BC_LOSSES``)
AUTHORS_THETA_LOSS = "authors_future"
#: how a theta head is pretrained under the protocols (issue 16): ours (BC) or the authors'
THETA_LOSSES = ("bc", AUTHORS_THETA_LOSS)


class AuthorsFutureLoss(LossModule):
    """The authors' theta loss over this and the episode's later corrections (see the module doc).

    Reads the model's in-keys and ``future`` [B, N] (``object``, ``correction``, ``valid``: the replay buffer's
    ``future=True``); writes ``loss_bc`` (what the training loop minimises) and ``accuracy`` (the
    masked argmax decision against the current correction, as :class:`~blrhac_rl.objectives.bc.BCLoss` counts it).
    """

    out_keys = ["loss_bc", "accuracy"]
    #: the batches must carry ``future`` (``make_replay_buffer(..., future=True)``)
    reads_future = True

    @staticmethod
    def fits(head: str) -> bool:
        """It trains theta_hat: the heads that produce one."""
        return HEADS[head].produces_theta

    def __init__(self, model):
        super().__init__()
        if keys.THETA_HAT not in list(getattr(model, "out_keys", [])):
            raise ValueError("loss=authors_future: expected a model whose head outputs theta_hat (model.head=prior)")
        self.model = model

    @property
    def in_keys(self):
        return list(getattr(self.model, "in_keys", [])) + [keys.FUTURE]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        future = tensordict.get(keys.FUTURE, None)
        if future is None:
            raise KeyError("AuthorsFutureLoss: no 'future' in the batch; make the replay buffer with future=True")
        n = future.shape[-1]
        if n < 2:
            raise ValueError(f"future: the authors' loss needs episodes of at least 2 decisions, got {n}")
        td = self.model(tensordict.copy())
        theta = td.get(keys.THETA_HAT)  # (B, O, L)
        objects = future.get(keys.OBJECT)[:, : n - 1]
        labels = future.get(keys.CORRECTION)[:, : n - 1]
        rows = theta.gather(1, objects.unsqueeze(-1).expand(-1, -1, theta.shape[-1]))  # (B, N - 1, L)
        nll = -torch.log_softmax(rows, -1).gather(-1, labels.unsqueeze(-1)).squeeze(-1)
        inside = future.get(keys.VALID)[:, 1:]  # offset k is scored while offset k + 1 is still in the episode
        past = (~inside).sum(0)
        per_offset = torch.where(inside, nll, 0.0).sum(0) / past.clamp_min(1)
        loss = torch.where(past > 0, per_offset, 0.0).sum() / (n - 1)
        with torch.no_grad():
            accuracy = (td.get(keys.LOGITS).argmax(-1) == tensordict.get(keys.CORRECTION)).float().mean()
        return TensorDict({"loss_bc": loss, "accuracy": accuracy}, batch_size=[])
