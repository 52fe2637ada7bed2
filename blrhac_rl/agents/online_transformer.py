"""The Online Transformer baseline (paper Sec. "Test-Time Adaptation"): fine-tune all of the pretrained model's
parameters on the person's data between episodes, keep the per-decision computation constant.

During an episode the agent acts with its current copy of the pretrained ``prior``-head model on the live
history (theta_hat = M(history)) and does not learn; it only stores every decision's window together with the
person's correction. At :meth:`~OnlineTransformerAgent.end_episode` it takes ``sgd_steps`` plain SGD steps
(``torch.optim.SGD``'s update without momentum or weight decay; the paper sweeps lr in 1e-2..1e-5 and uses
five steps) on **all** of the model's parameters, each step on the full batch of everything collected from
that person so far (every window of every episode), with the behaviour-cloning cross-entropy of
:mod:`blrhac_rl.objectives.bc` (:func:`~blrhac_rl.objectives.bc.bc_nll`):
``mean_t -log softmax(logits_t)[a_c_t]`` over the vacant locations.

One model per person
--------------------
Each batch element is a different person, so each has its own copy of the parameters: one TensorDict of batch
size [B] (:attr:`OnlineTransformerAgent.params`, keys as ``model.state_dict()`` has them, nested), made by
expanding ``TensorDict.from_module(model)``'s parameters to [B]. The model is run under ``torch.func.vmap`` over
that batch dimension with ``params.to_module(model)`` inside the vmapped function, both to act (one window per
person) and to fine-tune (``vmap(grad(loss))`` over the TensorDict: person i's gradient is computed from person
i's parameters and data only, so batch elements stay independent). The loss is the shared
:func:`~blrhac_rl.objectives.bc.bc_nll`, averaged over the person's (kept) decisions. One in-place
``params.add_(grads, alpha=-lr)`` then updates all people at once: that is exactly what ``torch.optim.SGD``
without momentum or weight decay does to each parameter, so it is B independent SGD steps, without the
optimizer's requirement of leaf tensors carrying ``.grad``. Buffers (e.g. the causal mask, the token tables,
non-persistent ones included) are not fine-tuned, so they are not copied per person: they stay on the model and
every person's call reads them there.

Cost: one update is ``sgd_steps`` forward+backward passes over B * T windows of K steps (T = decisions
collected from each person so far), i.e. the compute of fine-tuning B separate models, but batched: no Python
loop over people and no B deep copies of the module. Measured on the ``small`` preset (N = 5 steps per episode)
with the default ``ModelConfig`` (transformer, d_model 32, 2 layers, K = 50) on 2 shared CPU cores, 5 SGD
steps: B = 100 people, T = 5 / 10 / 20 windows each: about 0.7 / 1.4 / 3.3 s per update (~0.3 ms per window
per SGD step, growing about linearly with T); B = 1: 0.05-0.08 s. Memory is bounded by running ``vmap`` in
chunks of people (``chunk_windows`` windows per chunk); the parameters take B times the model's size. On CPU
the fused attention kernel has no vmap batching rule, so PyTorch loops over people inside that one kernel (its
"performance drop" warning, silenced here); the result is the same.

The model is fine-tuned in eval mode (no dropout): the update is a deterministic function of the person's
data, which keeps people independent and runs reproducible.
"""

from __future__ import annotations

import copy
import warnings

import torch
from tensordict import TensorDict, TensorDictBase
from torch.func import grad, vmap

from .. import checks, keys
from ..data.live import LiveHistory
from ..objectives.bc import bc_nll
from .base import Agent
from .blrhac import check_prior_model, correction_of

_FALLBACK_WARNING = r".*performance drop because we have not yet implemented the batching rule.*"


class OnlineTransformerAgent(Agent):
    """Acts with a per-person copy of the pretrained model; fine-tunes each copy between episodes.

    Args:
        model: the pretrained ``prior``-head :class:`~blrhac_rl.modules.model.PreferenceModel` (the paper's
            causal transformer; any backbone with the prior head works). The agent copies it; the caller's
            model is never modified.
        batch_size: B, one person per batch element.
        lr: SGD learning rate >= 0 (0, or ``sgd_steps=0``, never changes the weights).
        sgd_steps: SGD steps per :meth:`end_episode` (paper: 5).
        seed: seeds the tie-breaking stream.
        device: where the parameters, the history and the collected data live.
        chunk_windows: at most this many windows go through one vectorised fine-tuning pass (people are
            processed in chunks of ``max(1, chunk_windows // T)``); bounds memory, not the result.
        batch_windows: 0 (default, the paper) fine-tunes each SGD step on everything collected; a positive
            value uses a random minibatch of that many of the collected decisions per step (the same decision
            times for every person, so people stay independent) — it bounds the update's cost on a CPU.

    ``act`` reads ``object``, ``action_mask``, ``rack``, ``remaining``, ``step_index``; ``learn`` (after
    ``env.step``) reads ``("next", "correction")``, stores (window, correction) and records the step into the
    history.
    """

    def __init__(
        self,
        model,
        batch_size: int,
        lr: float = 1e-3,
        sgd_steps: int = 5,
        seed: int = 0,
        device: str | torch.device = "cpu",
        chunk_windows: int = 8192,
        batch_windows: int = 0,
    ):
        check_prior_model(model, "OnlineTransformerAgent")
        super().__init__(model.num_objects, model.num_locations, batch_size, seed=seed, device=device)
        self.lr = checks.learning_rate(lr)
        checks.integer(sgd_steps, "sgd_steps", low=0)
        checks.positive_int(chunk_windows, "chunk_windows")
        checks.integer(batch_windows, "batch_windows", low=0)
        self.sgd_steps, self.chunk_windows, self.batch_windows = sgd_steps, chunk_windows, batch_windows
        net = copy.deepcopy(model).to(self.device).eval()
        net.requires_grad_(False)
        self.model = net  #: the architecture and the buffers (its own weights stay the pretrained ones)
        self.in_keys = list(net.in_keys)
        names = [tuple(name.split(".")) for name, _ in net.named_parameters()]
        #: the pretrained weights: the model's parameters as an unbatched TensorDict (buffers stay on the model)
        self.pretrained = TensorDict.from_module(net).select(*names).detach().clone()
        #: per-person parameters: the pretrained TensorDict expanded to batch size [B] (one copy per person)
        self.params = self.pretrained.expand(self.batch_size).clone()
        self.history = LiveHistory(
            self.batch_size, net.config.history, self.num_objects, self.num_locations, device=self.device
        )
        self._window: TensorDict | None = None
        self._episode: list[TensorDict] = []  # this episode's (window, label) per decision, each (B,)
        self.data: TensorDict | None = None  #: everything collected so far, (B, T); ``weight`` False = forgotten
        self.last_loss: torch.Tensor | None = None  #: per-person fine-tuning loss before the last SGD step (B,)

    # ------------------------------------------------------------------ people
    def new_person(self, mask: torch.Tensor | None = None) -> None:
        """Restore the pretrained weights, and forget the history and the data, of the rows in ``mask``."""
        rows = self._rows(mask)
        bool_mask = torch.zeros(self.batch_size, dtype=torch.bool, device=self.device)
        bool_mask[rows] = True
        self.params[rows] = self.pretrained.expand(len(rows))
        self.history.clear(bool_mask)
        self._window = None
        for step in self._episode:
            step.set("weight", step.get("weight") & ~bool_mask)
        if self.data is not None:
            self.data.set("weight", self.data.get("weight") & ~bool_mask.unsqueeze(1))
            if not bool(self.data.get("weight").any()):
                self.data = None
        if bool(bool_mask.all()):
            self._episode = []

    # ------------------------------------------------------------------ the model, per person
    def _run(self, params: TensorDictBase, *inputs: torch.Tensor):
        """One person's model: their parameters swapped into the shared module for this call only."""
        with params.to_module(self.model):
            return self.model.module(*inputs)

    def forward(self, inputs: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """logits (B, T, L) and theta_hat (B, T, O, L) of every person's own model on their windows (B, T, ...)."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_FALLBACK_WARNING)
            return vmap(self._run)(self.params, *inputs)

    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        window = self.history.window(tensordict)
        self._window = window
        inputs = tuple(window.get(key).unsqueeze(1) for key in self.in_keys)
        _, theta_hat = self.forward(inputs)
        return theta_hat.squeeze(1)

    # ------------------------------------------------------------------ learning
    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """Store the window just acted on with its correction and record the step; no weight changes.

        Returns ``accuracy`` (share of the agent's placements the person did not correct)."""
        correction = correction_of(tensordict)
        if self._window is None:
            raise RuntimeError("OnlineTransformerAgent.learn: call act on this step's observation first")
        sample = self._window.select(*self.in_keys)
        sample.set(keys.CORRECTION, correction.to(self.device).long())
        sample.set("weight", torch.ones(self.batch_size, dtype=torch.bool, device=self.device))
        self._episode.append(sample)
        self._window = None
        self.history.record(tensordict, correction)
        accuracy = (tensordict.get(keys.ACTION).to(correction.device) == correction).float().mean()
        return TensorDict({"accuracy": accuracy}, batch_size=[])

    def _loss(self, params, inputs, label, weight):
        """One person's BC loss: :func:`bc_nll` averaged over their kept (``weight``) windows."""
        logits, _ = self._run(params, *inputs)
        nll = bc_nll(logits, label)
        w = weight.to(nll.dtype)
        loss = (nll * w).sum() / w.sum().clamp_min(1.0)
        return loss, loss.detach()

    heavy_update = True

    def cost_calls(self, observation: TensorDictBase, stepped: TensorDictBase):
        """An update is :meth:`end_episode` (its SGD steps over everything collected); ``learn`` only stores data."""
        return {**super().cost_calls(observation, stepped), "update": self.end_episode}

    def end_episode(self) -> None:
        """Append this episode's data, take ``sgd_steps`` SGD steps per person, start the next episode."""
        self.history.new_episode()
        if self._episode:
            block = torch.stack(self._episode, dim=1)
            self.data = block if self.data is None else torch.cat([self.data, block], dim=1)
            self._episode = []
        if self.data is None or self.lr == 0 or self.sgd_steps == 0:
            return
        self.fine_tune(self.data, self.sgd_steps)

    def fine_tune(self, data: TensorDict, steps: int) -> None:
        """``steps`` SGD steps of every person's model on their rows of ``data`` (B, T): full batch, or a
        random minibatch of ``batch_windows`` decision times per step."""
        t = data.shape[1]
        size = t if not self.batch_windows else min(t, self.batch_windows)
        chunk = max(1, self.chunk_windows // max(1, size))
        per_person = vmap(grad(self._loss, has_aux=True), chunk_size=chunk)
        for _ in range(steps):
            batch = data
            if size < t:
                columns = torch.randperm(t, generator=self.generator, device=self.device)[:size]
                batch = data[:, columns]
            inputs = tuple(batch.get(key) for key in self.in_keys)
            label, weight = batch.get(keys.CORRECTION), batch.get("weight")
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=_FALLBACK_WARNING)
                grads, loss = per_person(self.params, inputs, label, weight)
            with torch.no_grad():
                self.params.add_(grads, alpha=-self.lr)  # torch.optim.SGD's step (no momentum/decay), per person
            self.last_loss = loss

    def person_state(self, index: int) -> dict[str, torch.Tensor]:
        """Person ``index``'s current model as a state dict of the wrapped model (loads into a copy of it)."""
        state = {name: value.clone() for name, value in self.model.state_dict().items()}
        state.update(self.params[index].flatten_keys(".").clone().to_dict())
        return state
