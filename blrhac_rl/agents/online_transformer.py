"""The Online Transformer baseline (paper Sec. "Test-Time Adaptation"): fine-tune all of the pretrained model's
parameters on the person's data between episodes, keep the per-decision computation constant.

During an episode the agent acts with its current copy of the pretrained ``prior``-head model on the live
history (theta_hat = M(history)) and does not learn; it only stores every decision's window together with the
person's correction. At :meth:`~OnlineTransformerAgent.end_episode` it takes ``sgd_steps`` plain SGD steps
(``torch.optim.SGD``'s update without momentum or weight decay) on **all** of the model's parameters, each step
on the person's last K decisions (K = the model's context window, ``model.config.history``), with the
behaviour-cloning cross-entropy of :mod:`blrhac_rl.objectives.bc` (:func:`~blrhac_rl.objectives.bc.bc_nll`):
``mean_t -log softmax(logits_t)[a_c_t]`` over the vacant locations. That is the authors' evaluator's schedule
(``facebookresearch/blr-hac``, ``eval_online_sgd``: 5 SGD steps after every episode on the last K steps; the
paper sweeps the learning rate over 1e-2..1e-5); their loss is summed, unmasked and in train mode instead
(``loss="authors_sum"``, issue 16 fact 13; :mod:`~blrhac_rl.agents.per_person`).

Every person has their own copy of the weights, run and fine-tuned for all people at once under ``vmap``
(:class:`~blrhac_rl.agents.per_person.PersonModels`). Cost: one update is ``sgd_steps`` forward+backward passes
over B * min(T, K) windows of K steps (T = decisions seen so far), i.e. the compute of fine-tuning B separate
models, batched: no Python loop over people and no B deep copies of the module.

``finetune="first_episode"`` is the authors' nonstationary evaluator (``eval_switching_sgd``, update_counter
10000): the weights are fine-tuned only after the first episode with each person, on that episode's decisions;
:meth:`~OnlineTransformerAgent.next_person` (their per-person buffers) forgets the data and keeps the weights.

``acting="step_table"`` is how both of the authors' evaluators (``eval_online_sgd``, ``eval_switching_sgd``) act
(issue 16, fact 10): not with psi on the live history at every decision, but with a theta_hat per step index of the
episode (their ``pref_recon[i]``). In the first episode after a reset it is psi's output at that step's decision
(psi runs there, as ours does); after every fine-tuning it becomes, for each step index, the mean of the
fine-tuned model's outputs over the person's kept decisions at that step index, and psi runs at no decision
until the next fine-tuning. So after a switch of person without a reset the agent acts with the last person's
table until it fine-tunes again.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from .. import checks, keys
from .base import Agent, psi_history
from .blrhac import check_prior_model, correction_of
from .per_person import CHUNK_WINDOWS, FINETUNE_LOSSES, PersonModels

#: when the weights are fine-tuned: after every episode, or after each person's first only
FINETUNES = ("every_episode", "first_episode")
#: how the agent acts: psi on the live history at every decision (ours), or the authors' table per step index
ACTINGS = ("live", "step_table")


class OnlineTransformerAgent(Agent):
    """Acts with a per-person copy of the pretrained model; fine-tunes each copy between episodes.

    Args:
        model: the pretrained ``prior``-head :class:`~blrhac_rl.modules.model.PreferenceModel` (the paper's
            causal transformer; any backbone with the prior head works). The agent copies it; the caller's
            model is never modified.
        batch_size: B, one person per batch element.
        lr: SGD learning rate >= 0 (0, or ``sgd_steps=0``, never changes the weights).
        sgd_steps: SGD steps per :meth:`end_episode` (paper: 5).
        seed: seeds the tie-breaking stream (and the minibatches of ``batch_windows``).
        device: where the parameters, the history and the collected data live.
        chunk_windows: at most this many windows go through one vectorised fine-tuning pass; bounds memory
            (and time: see :data:`~blrhac_rl.agents.per_person.CHUNK_WINDOWS`), never the result.
        batch_windows: 0 (default, the authors) fine-tunes each SGD step on all of the last K decisions; a
            positive value uses a random minibatch of that many of them per step (cheaper, weaker).
        context: how many of the person's latest decisions the fine-tuning sees (default: the model's K).
        finetune: ``every_episode`` (the paper; the authors' stationary ``eval_online_sgd``) or ``first_episode``
            (the authors' ``eval_switching_sgd``: only after each person's first episode; see the module doc).
        first_sequence: the split's first sequence's locations, for a psi trained on the authors' rack (as
            :class:`~blrhac_rl.agents.blrhac.BLRHACAgent`); None for ours.
        acting: ``live`` (ours) or ``step_table`` (the authors' evaluators; see the module doc).
        loss: the fine-tuning loss, ``bc_mean`` (ours) or ``authors_sum`` (their ``loss_fn[1]`` in train mode;
            :data:`~blrhac_rl.agents.per_person.FINETUNE_LOSSES`).

    ``act`` reads ``object``, ``action_mask``, ``rack``, ``remaining``, ``step_index``; ``learn`` (after
    ``env.step``) reads ``("next", "correction")``, stores (window, correction) and records the step into the
    history.
    """

    heavy_update = True
    authors_rolling_window = False  # their eval_switching_sgd keeps every decision's hit

    def __init__(
        self,
        model,
        batch_size: int,
        lr: float = 1e-3,
        sgd_steps: int = 5,
        seed: int = 0,
        device: str | torch.device = "cpu",
        chunk_windows: int = CHUNK_WINDOWS,
        batch_windows: int = 0,
        context: int | None = None,
        finetune: str = "every_episode",
        first_sequence=None,
        acting: str = "live",
        loss: str = "bc_mean",
    ):
        check_prior_model(model, "OnlineTransformerAgent")
        super().__init__(model.num_objects, model.num_locations, batch_size, seed=seed, device=device)
        self.lr = checks.learning_rate(lr)
        checks.integer(sgd_steps, "sgd_steps", low=0)
        checks.positive_int(chunk_windows, "chunk_windows")
        checks.integer(batch_windows, "batch_windows", low=0)
        self.context = checks.positive_int(context if context is not None else model.config.history, "context")
        self.sgd_steps, self.batch_windows = sgd_steps, batch_windows
        self.finetune = checks.choice(finetune, "finetune", FINETUNES)
        self.acting = checks.choice(acting, "acting", ACTINGS)
        self.loss = checks.choice(loss, "loss", FINETUNE_LOSSES)
        #: acting="step_table": theta_hat per step index (B, S, O, L; an episode has at most S steps, the preset's
        #: places), and which people act with psi at the decisions (their first episode after a reset)
        o, l = model.num_objects, model.num_locations
        self.table = torch.zeros((self.batch_size, model.places.size, o, l), device=self.device)
        self.live = torch.ones(self.batch_size, dtype=torch.bool, device=self.device)
        self._first_episode = True  # no episode ended yet with the current people (finetune="first_episode")
        self.models = PersonModels(model, self.batch_size, self.device, chunk_windows)
        self.history = psi_history(model, self.batch_size, self.device, first_sequence)
        self._window: TensorDict | None = None
        self._episode: list[TensorDict] = []  # this episode's (window, label) per decision, each (B,)
        self.data: TensorDict | None = None  #: the last ``context`` decisions, (B, T); ``weight`` False = forgotten
        self._pending = False  # end_episode's SGD steps, run when their result is first needed (see flush)

    @property
    def params(self) -> TensorDict:
        """Every person's weights, a TensorDict of batch size [B]."""
        self.flush()
        return self.models.params

    @property
    def pretrained(self) -> TensorDict:
        """The pretrained weights, unbatched."""
        return self.models.pretrained

    @property
    def model(self):
        """The wrapped architecture (its own weights stay the pretrained ones)."""
        return self.models.model

    @property
    def last_loss(self) -> torch.Tensor | None:
        self.flush()
        return self.models.last_loss

    # ------------------------------------------------------------------ people
    def new_person(self, mask: torch.Tensor | None = None) -> None:
        """Restore the pretrained weights, and forget the history and the data, of the rows in ``mask``."""
        rows = self._rows(mask)
        bool_mask = torch.zeros(self.batch_size, dtype=torch.bool, device=self.device)
        bool_mask[rows] = True
        self.flush()
        self.models.reset(rows)
        self.history.clear(bool_mask)
        self.table[rows] = 0.0
        self.live[rows] = True
        self._window = None
        for step in self._episode:
            step.set("weight", step.get("weight") & ~bool_mask)
        if self.data is not None:
            self.data.set("weight", self.data.get("weight") & ~bool_mask.unsqueeze(1))
            if not bool(self.data.get("weight").any()):
                self.data = None
        if bool(bool_mask.all()):
            self._episode = []
            self._first_episode = True

    def next_person(self) -> None:
        """The authors' per-person buffers: forget the data (and the episode's history), keep the weights; with
        ``finetune="first_episode"`` the coming episode is fine-tuned on again."""
        self.flush()
        self.history.clear(torch.ones(self.batch_size, dtype=torch.bool, device=self.device))
        self._window, self._episode, self.data = None, [], None
        self._first_episode = True

    # ------------------------------------------------------------------ acting
    def estimate(self, tensordict: TensorDictBase) -> torch.Tensor:
        self.flush()
        window = self.history.window(tensordict)
        self._window = window
        if self.acting == "step_table" and not bool(self.live.any()):
            return self._table_row(window)
        self.psi_calls += 1
        _, theta_hat = self.models(window.select(*self.models.in_keys).unsqueeze(1))
        theta_hat = theta_hat.squeeze(1)
        if self.acting == "step_table":  # their pref_recon[i] = psi's output, in the first episode after a reset
            rows = torch.arange(self.batch_size, device=self.device)
            step = window.get(keys.STEP_INDEX).to(self.device)
            self.table[rows[self.live], step[self.live]] = theta_hat[self.live]
            theta_hat = torch.where(self.live.view(-1, 1, 1), theta_hat, self._table_row(window))
        return theta_hat

    def _table_row(self, window: TensorDictBase) -> torch.Tensor:
        rows = torch.arange(self.batch_size, device=self.device)
        return self.table[rows, window.get(keys.STEP_INDEX).to(self.device)].clone()

    def _refresh_table(self) -> None:
        """The authors' ``pref_recon`` after a fine-tuning: for every step index, the mean of each person's
        fine-tuned model's theta_hat over their kept decisions at that step index (a step with none keeps its row)."""
        step, kept = self.data.get(keys.STEP_INDEX).long(), self.data.get("weight")
        t = self.data.shape[1]
        width = max(1, self.models.chunk_windows // self.batch_size)
        theta = torch.cat([self.models(self.data[:, i:i + width].select(*self.models.in_keys))[1] for i in range(0, t, width)], 1)
        onehot = torch.nn.functional.one_hot(step, self.table.shape[1]).to(theta.dtype) * kept.unsqueeze(-1)  # (B, T, S)
        counts = onehot.sum(1)  # (B, S)
        means = torch.einsum("bts,btol->bsol", onehot, theta) / counts.clamp_min(1).view(*counts.shape, 1, 1)
        self.table = torch.where((counts > 0).view(*counts.shape, 1, 1), means, self.table)

    # ------------------------------------------------------------------ learning
    def learn(self, tensordict: TensorDictBase) -> TensorDict:
        """Store the window just acted on with its correction and record the step; no weight changes.

        Returns ``accuracy`` (share of the agent's placements the person did not correct)."""
        correction = correction_of(tensordict)
        if self._window is None:
            raise RuntimeError("OnlineTransformerAgent.learn: call act on this step's observation first")
        sample = self._window.select(*self.models.in_keys, keys.STEP_INDEX)  # the step: where its episode began
        sample.set(keys.CORRECTION, correction.to(self.device).long())
        sample.set("weight", torch.ones(self.batch_size, dtype=torch.bool, device=self.device))
        self._episode.append(sample)
        self._window = None
        self.history.record(tensordict, correction)
        accuracy = (tensordict.get(keys.ACTION).to(correction.device) == correction).float().mean()
        return TensorDict({"accuracy": accuracy}, batch_size=[])

    def cost_calls(self, observation: TensorDictBase, stepped: TensorDictBase):
        """An update is :meth:`end_episode` and its SGD steps on the last K decisions; ``learn`` only stores data."""
        return {**super().cost_calls(observation, stepped), "update": self._update}

    def _update(self) -> None:
        self.end_episode()
        self.flush()

    def psi_call(self, observation: TensorDictBase):
        self.flush()
        window = self.history.window(observation).select(*self.models.in_keys).unsqueeze(1)
        return lambda: self.models(window)

    def end_episode(self) -> None:
        """Keep the last ``context`` decisions and start the next episode; the ``sgd_steps`` SGD steps per person
        follow, when their result is first needed (:meth:`flush`)."""
        self.flush()
        self.history.new_episode()
        if self._episode:
            block = torch.stack(self._episode, dim=1)
            self.data = block if self.data is None else torch.cat([self.data, block], dim=1)
            self.data = self.data[:, -self.context:]
            self._episode = []
        due = self._first_episode or self.finetune == "every_episode"
        self._first_episode = False
        self._pending = due and self.data is not None and self.lr > 0 and self.sgd_steps > 0
        if self.acting == "step_table":  # their table is remade after every update, at a zero lr too
            self._pending = self._pending or (due and self.data is not None)
            self.live[:] = False

    def flush(self) -> None:
        """Take the SGD steps the last :meth:`end_episode` owes, if not yet taken. Everything that reads the
        weights calls it first, so deferring never changes a result: it only skips the steps after a person's
        last episode, which nothing reads (the
        last of the protocol's 21 updates, the costliest with a full context)."""
        if self._pending:
            self._pending = False
            if self.lr > 0 and self.sgd_steps > 0:
                self.models.fine_tune(self.data, self.sgd_steps, self.lr, self.batch_windows, self.generator, self.loss,
                                      self.dropout_generator)
            if self.acting == "step_table":
                self._refresh_table()

    def person_state(self, index: int) -> dict[str, torch.Tensor]:
        """Person ``index``'s current model as a state dict of the wrapped model (loads into a copy of it)."""
        self.flush()
        return self.models.person_state(index)
