"""One copy of a pretrained model per person, run and fine-tuned for all people at once.

Each batch element is a different person, so each has its own copy of the parameters: one TensorDict of batch
size [B] (:attr:`PersonModels.params`, keys as ``model.state_dict()`` has them, nested), made by expanding
``TensorDict.from_module(model)``'s parameters to [B]. The model is run under ``torch.func.vmap`` over that batch
dimension with ``params.to_module(model)`` inside the vmapped function, both to act (one window per person) and to
fine-tune (``vmap(grad(loss))`` over the TensorDict: person i's gradient is computed from person i's parameters
and data only, so batch elements stay independent). One in-place ``params.add_(grads, alpha=-lr)`` then updates
all people at once: exactly what ``torch.optim.SGD`` without momentum or weight decay does to each parameter, so
it is B independent SGD steps, without the optimizer's requirement of leaf tensors carrying ``.grad``. Buffers
(the causal mask, the token tables) are not fine-tuned, so they are not copied per person.

The copy's attention and its tokeniser's bag run unfused
(:attr:`~blrhac_rl.modules.backbones.CausalSelfAttention.fused`, :attr:`~blrhac_rl.modules.tokens.StepEmbedding.fused`
= False): the fused CPU kernels have no vmap batching rule, so under vmap PyTorch would loop over people inside
them; the unfused forms are the same computation as batched matmuls, gathers and sums. Under our loss the models run in eval mode (no
dropout): an update is a deterministic function of the person's data, which keeps people independent and runs reproducible.

Two fine-tuning losses (:data:`FINETUNE_LOSSES`): ``bc_mean``, ours, the BC cross-entropy over the vacant locations,
averaged over the person's kept decisions, in eval mode; ``authors_sum``, the authors' (issue 16, fact 13:
``evaluators.py``'s ``loss_fn[1] = nn.CrossEntropyLoss(reduction='sum')`` on the placed object's theta row, after
``model.train()``): summed over the decisions, over all L locations (occupied ones included), with the model's
dropout on. A step of their loss is the mean's step times the number of decisions, so it needs its own learning
rate. Dropout's masks come from a seed drawn for each SGD step from a generator the caller seeds (the agents'
own ``dropout`` stream), so runs stay reproducible; a person's masks then depend on the batch they are fine-tuned in.

The fine-tuning windows of consecutive decisions slide by one step, so they are gathered from one sequence of
steps per person (:meth:`PersonModels.shared_steps`, ``PreferenceNet.forward_shared``): phi and the step
projection run once per step, not once per window position. A batch of one skips vmap (:meth:`PersonModels._one_person`).
"""

from __future__ import annotations

import copy
import functools
import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torch.func import grad, vmap

from .. import keys
from ..objectives.bc import bc_nll

_FALLBACK_WARNING = r".*performance drop because we have not yet implemented the batching rule.*"
#: Windows per vectorised fine-tuning pass. Small passes are faster, not only leaner: at 8192 windows of K = 50
#: (100 people at once in small) every activation is tens of MB, which glibc maps and unmaps per op, and the
#: page faults cost as much as the arithmetic (a 100-person protocol: 76 s, 46 s of it in the kernel, vs 47 s
#: at 500 windows). People are independent, so the chunking never changes a result.
CHUNK_WINDOWS = 512
#: Window lengths of a fine-tuning pass are rounded up to a multiple of this (fewer, larger passes).
WINDOW_BUCKET = 10
#: How psi is fine-tuned at test time (see the module doc): ours, or the authors' loss_fn[1] in train mode.
FINETUNE_LOSSES = ("bc_mean", "authors_sum")


class PersonModels:
    """B copies of ``model`` (a PreferenceModel): act with, and fine-tune, every person's own copy.

    Args:
        model: the pretrained model; it is deep-copied, the caller's is never modified.
        batch_size: B.
        device: where the parameters live.
        chunk_windows: at most this many windows go through one vectorised fine-tuning pass (people are
            processed in chunks); bounds memory, not the result.
    """

    def __init__(self, model, batch_size: int, device: str | torch.device = "cpu", chunk_windows: int = CHUNK_WINDOWS):
        net = copy.deepcopy(model).to(device).eval()
        net.requires_grad_(False)
        for module in net.modules():
            if hasattr(module, "fused"):
                module.fused = False
        self.model = net  #: the architecture and the buffers (its own weights stay the pretrained ones)
        self.batch_size, self.chunk_windows = batch_size, chunk_windows
        self.window_bucket = WINDOW_BUCKET  #: window lengths of a pass are rounded up to a multiple of this
        self.in_keys = list(net.in_keys)
        names = [tuple(name.split(".")) for name, _ in net.named_parameters()]
        #: the pretrained weights: the model's parameters as an unbatched TensorDict (buffers stay on the model)
        self.pretrained = TensorDict.from_module(net).select(*names).detach().clone()
        #: per-person parameters: the pretrained TensorDict expanded to batch size [B] (one copy per person)
        self.params = self.pretrained.expand(batch_size).clone()
        self.last_loss: torch.Tensor | None = None  #: per-person loss before the last SGD step (B,)

    def reset(self, rows: torch.Tensor) -> None:
        """Restore the pretrained weights of ``rows``."""
        self.params[rows] = self.pretrained.expand(len(rows))

    def _run(self, params: TensorDictBase, *inputs: torch.Tensor):
        """One person's model: their parameters swapped into the shared module for this call only."""
        with params.to_module(self.model):
            return self.model.module(*inputs)

    def _run_shared(self, params: TensorDictBase, *inputs: torch.Tensor):
        """:meth:`_run` on windows given as one sequence of steps (``PreferenceNet.forward_shared``)."""
        with params.to_module(self.model):
            return self.model.module.forward_shared(*inputs)

    def inputs(self, windows: TensorDictBase) -> tuple[torch.Tensor, ...]:
        return tuple(windows.get(key) for key in self.in_keys)

    @torch.no_grad()
    def __call__(self, windows: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """logits (B, T, L) and theta_hat (B, T, O, L) of every person's own model on their windows (B, T)."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_FALLBACK_WARNING)
            return vmap(self._run)(self.params, *self.inputs(windows))

    def _loss(self, params, inputs, label, weight, total, shared=False):
        """One person's share of their BC loss: :func:`bc_nll` summed over their kept (``weight``) windows here,
        over ``total``, their kept windows in all (so the shares of several column groups add up to the mean)."""
        logits, _ = (self._run_shared if shared else self._run)(params, *inputs)
        nll = bc_nll(logits, label)
        loss = (nll * weight.to(nll.dtype)).sum() / total
        return loss, loss.detach()

    def column_groups(self, data: TensorDict) -> list[tuple[int, torch.Tensor]]:
        """The decision times (columns) of ``data`` grouped by how many steps of their windows any person has
        (valid), rounded up to a multiple of :attr:`window_bucket`: ``[(steps, columns), ...]``. With a backbone
        that reads short windows, a group runs on its last ``steps`` steps only: a person's first decisions are
        mostly padding (small's first update: 5 steps of 50), which costs what real steps cost and changes
        nothing."""
        k = data.get(self.in_keys[0]).shape[-1]
        if not getattr(self.model.module.backbone, "short_windows", False):
            return [(k, torch.arange(data.shape[1], device=data.device))]
        valid = data.get((keys.HISTORY, keys.VALID))  # (B, T, K), the current step last
        steps = (k - valid.int().argmax(-1)).amax(0)  # (T,): from the first valid step to the end, for anyone
        bucket = self.window_bucket
        steps = ((steps + bucket - 1) // bucket * bucket).clamp(1, k)
        return [(int(n), (steps == n).nonzero().squeeze(1)) for n in steps.unique().tolist()]

    def _one_person(self, input_dims, params, inputs, label, weight, total, shared):
        """``vmap(grad(loss), in_dims=(0, input_dims, 0, 0, 0, None))``'s result for a batch of one person, by plain
        autograd on their copy: vmap's and grad's per-op cost is most of a one-person update (the live
        assistant's, compute.csv's), 4x its arithmetic."""
        dims = input_dims if isinstance(input_dims, tuple) else (input_dims,) * len(inputs)
        inputs = tuple(x if d is None else x[0] for x, d in zip(inputs, dims))
        leaves = params[0].clone().requires_grad_(True)
        with torch.enable_grad():
            loss, value = self._loss(leaves, inputs, label[0], weight[0], total[0], shared)
            names = list(leaves.keys(include_nested=True, leaves_only=True))
            grads = torch.autograd.grad(loss, [leaves.get(name) for name in names])
        return TensorDict(dict(zip(names, grads)), batch_size=[]).unsqueeze(0), value.unsqueeze(0)

    def shared_steps(self, data: TensorDict) -> tuple[TensorDict, torch.Tensor] | None:
        """``data``'s windows as one sequence of steps per person, when they are that: ``(steps, index)``, the
        steps (B, S + T) and the window index (T, K) into them (window t = ``steps[:, index[t]]``); else None.

        The windows of consecutive decisions slide by one step: window t is steps t .. t + K - 2 of the person's
        sequence (each with its correction, the label of its own decision) followed by decision t's current step
        (correction unknown). So S = T + K - 1 known steps and T current ones hold all T x K window positions.
        Windows of the authors' padding (issue 16, fact 1) stop at their episode's start and repeat its first
        step before it: the same steps, window t's positions clamped at its episode's first decision, found from
        the decisions' ``step_index`` when ``data`` has it (the same for every person). Checked, not assumed: any
        other difference (a person forgotten in the middle of the data) gives None, and the windows are used as
        they are."""
        history = [key for key in self.in_keys if isinstance(key, tuple) and key[0] == keys.HISTORY]
        if getattr(self.model.module.backbone, "reads_tokens", False) or len(history) != 5:
            return None
        fields = [data.get(key) for key in history]  # object, correction, rack, remaining, valid: (B, T, K, ...)
        b, t, k = fields[0].shape[:3]
        if k < 2:
            return None
        label = data.get(keys.CORRECTION).to(fields[1].dtype)
        known = [torch.cat([x[:, 0, :-1], x[:, :, -1]], 1) for x in fields]  # (B, S, ...)
        known[1] = torch.cat([fields[1][:, 0, :-1], label], 1)
        slide = torch.arange(t, device=label.device).unsqueeze(1) + torch.arange(k - 1, device=label.device)
        if not (bool((fields[1][:, :, -1] == -1).all()) and bool(fields[4][:, :, -1].all())):
            return None
        if not all(torch.equal(x[:, :, :-1], seq[:, slide]) for x, seq in zip(fields, known)):
            step = data.get(keys.STEP_INDEX, None)  # (B, T): each decision's step in its episode
            if step is None or not bool((step == step[:1]).all()):
                return None
            first = torch.arange(t, device=label.device) - step[0].to(label.device)  # each episode's first decision
            slide = torch.maximum(slide, (first + k - 1).unsqueeze(1))  # its known row, where the window is padded
            if not all(torch.equal(x[:, :, :-1], seq[:, slide]) for x, seq in zip(fields, known)):
                return None
        s = t + k - 1
        steps = TensorDict(
            {str(i): torch.cat([seq, x[:, :, -1]], 1) for i, (seq, x) in enumerate(zip(known, fields))},
            batch_size=[b, s + t],
        )
        current = torch.arange(s, s + t, device=label.device).unsqueeze(1)
        return steps, torch.cat([slide, current], 1)

    def fine_tune(
        self, data: TensorDict, steps: int, lr: float, batch_windows: int = 0, generator: torch.Generator | None = None,
        loss: str = "bc_mean", dropout_generator: torch.Generator | None = None,
    ) -> None:
        """``steps`` SGD steps of every person's model on their rows of ``data`` (B, T: the model's inputs,
        ``correction`` and a bool ``weight``): full batch, or ``batch_windows`` random decision times per step
        drawn from ``generator`` (the same times for every person, so people stay independent). ``loss``: one of
        :data:`FINETUNE_LOSSES`; ``authors_sum`` draws each step's dropout seed from ``dropout_generator``."""
        if loss not in FINETUNE_LOSSES:
            raise ValueError(f"loss: expected one of {list(FINETUNE_LOSSES)}, got {loss!r}")
        authors = loss == "authors_sum"
        if authors and dropout_generator is None:
            raise ValueError("dropout_generator: the authors' loss runs the model's dropout; pass a seeded generator")
        if authors:
            self.model.train()
        try:
            self._fine_tune(data, steps, lr, batch_windows, generator, dropout_generator if authors else None)
        finally:
            self.model.eval()

    def _rng_devices(self) -> list[int]:
        """The CUDA devices whose random state dropout under the authors' loss reads (none on CPU)."""
        device = next(iter(self.pretrained.values(include_nested=True, leaves_only=True))).device
        return [device.index or 0] if device.type == "cuda" else []

    def _fine_tune(self, data, steps, lr, batch_windows, generator, dropout_generator) -> None:
        authors = dropout_generator is not None
        t = data.shape[1]
        size = t if not batch_windows else min(t, batch_windows)
        shared = self.shared_steps(data)
        input_dims = 0 if shared is None else (0,) * 5 + (None,) + (0,) * 4  # the shared path's window index: one for all
        in_dims = (0, input_dims, 0, 0, 0, None)
        for _ in range(steps):
            batch, chosen = data, torch.arange(t, device=data.device)
            if size < t:
                chosen = torch.randperm(t, generator=generator, device=data.device)[:size]
                batch = data[:, chosen]
            total = batch.get("weight").sum(1).to(torch.float32).clamp_min(1.0)
            if authors:  # a sum over the decisions, not their mean, and its dropout masks from a seed of ours
                total = torch.ones_like(total)
                dropout_seed = int(torch.randint(2**62, (1,), generator=dropout_generator, device=dropout_generator.device))
            grads = loss = None
            for part_index, (length, columns) in enumerate(self.column_groups(batch)):
                group = batch[:, columns]
                people = max(1, self.chunk_windows // len(columns))  # per pass; one pass skips vmap's chunking
                per_person = functools.partial(self._one_person, input_dims) if self.batch_size == 1 else vmap(
                    grad(self._loss, has_aux=True), in_dims=in_dims,
                    chunk_size=people if people < self.batch_size else None,
                    randomness="different" if authors else "error",
                )
                if shared is None:
                    inputs = tuple(x[:, :, -length:] if isinstance(key, tuple) and key[0] == keys.HISTORY else x
                                   for key, x in zip(self.in_keys, self.inputs(group)))
                else:
                    rows, index = torch.unique(shared[1][chosen[columns], -length:], return_inverse=True)
                    part = shared[0][:, rows]
                    current = [x for key, x in zip(self.in_keys, self.inputs(group)) if not isinstance(key, tuple)]
                    inputs = (*(part.get(str(i)) for i in range(5)), index, *current)
                if authors:  # every location's logit: an all-true vacancy mask leaves the theta row as it is
                    inputs = list(inputs)
                    at = self.in_keys.index(keys.ACTION_MASK) - len(self.in_keys)  # the current keys end both forms
                    inputs[at] = torch.ones_like(inputs[at])
                    inputs = tuple(inputs)
                with warnings.catch_warnings(), torch.random.fork_rng(devices=self._rng_devices(), enabled=authors):
                    warnings.filterwarnings("ignore", message=_FALLBACK_WARNING)
                    if authors:
                        torch.manual_seed(dropout_seed + part_index)
                    g, l = per_person(self.params, inputs, group.get(keys.CORRECTION), group.get("weight"), total, shared is not None)
                grads, loss = (g, l) if grads is None else (grads.add_(g), loss + l)
            with torch.no_grad():
                self.params.add_(grads, alpha=-lr)  # torch.optim.SGD's step (no momentum/decay), per person
            self.last_loss = loss

    def person_state(self, index: int) -> dict[str, torch.Tensor]:
        """Person ``index``'s current model as a state dict of the wrapped model (loads into a copy of it)."""
        state = {name: value.clone() for name, value in self.model.state_dict().items()}
        state.update(self.params[index].flatten_keys(".").clone().to_dict())
        return state
