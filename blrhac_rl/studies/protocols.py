"""Evaluation protocols: ours, the authors' (read in facebookresearch/blr-hac), and each of their options alone.

Issue 16 asks where our numbers differ from the paper's because the authors measured differently. Each
:class:`ProtocolOptions` field is one difference found in their code, switchable on its own; both change what
the models are trained on, so a model with an option is a model of its own (``models/<backbone>-<head>-<variant>``,
``ModelConfig.variant``):

* ``history_padding`` (model field ``history_padding``): ours ``left_pad``; theirs ``first_step``: ψ's windows
  stay in the episode and the positions before its start are copies of its first step, correction included, so
  at an episode's first decision the window holds that decision's label (``trainers.py`` ``get_batch``,
  ``evaluators.py`` ``ind = max(i - (pid + 1), 0)``).
* ``rack`` (model field ``rack``): ours ``episode``; theirs ``first_sequence``: their generator
  (``sample_sequences.py``) writes each step's rack with the location read from the split's *first* sequence
  (``sequences[step_i-1][7]``, the whole table indexed by step), so psi is shown this episode's objects where that
  sequence placed its own, in training and at evaluation alike; the vacancy mask still reads the true placements
  (their ``placement_map``, from the logged corrections). :func:`blrhac_rl.data.dataset.first_sequence_rack`.
* ``bc_mask`` (model field ``mask_occupied`` of the ``no_prior`` head): ours ``masked``; theirs ``unmasked``: the
  head without a theta prior is trained by a cross-entropy over every token and scored by the argmax over every
  token, with no vacancy mask (``trainers.py``'s BC loss over ``action_r_preds``, ``eval_prefs``'s argmax); ours
  masks occupied locations in both. ``unmasked`` spans the L locations; ``tokens`` also spans their non-location
  tokens (:data:`AUTHORS_HEAD_OUTPUTS` logits, ``model.head_outputs``), never a label, which their argmax may
  choose (protocol ``authors_bc_tokens``, outside ``both`` and ``authors`` until its effect is measured).
  Theta heads are masked under every protocol, as theirs are at evaluation.
* ``warm_start`` (adaptation, BLR-HAC): ours ``last`` (psi's last warm-up output, online steps from the first
  correction); theirs ``authors``: in the stationary run their ``eval_online`` (5 SGD steps on a per-person
  copy of psi, then the mean of its outputs; ``adapt.warm_start_init=authors``), in the nonstationary run their
  ``eval_online_switching`` (the sum of psi's outputs over the warm-up / (decisions - 1), no online step there;
  ``authors_sum``).
* ``switch_alpha`` (adaptation, the online rule's alpha in the nonstationary run): ours ``sweep`` (``adapt.lr``,
  the alpha the paper's sweep keeps); theirs ``one``: ``eval_online_switching`` adds the rank-one update with no
  step size.
* ``switch_schedule`` (adaptation, how the nonstationary run meets people): ours ``partner`` (every person for
  ``switch_episode`` episodes, then a random other person's preference); theirs ``blocks``
  (``adapt.switch_schedule=blocks``): the people in a random order in blocks of 4 for BLR-HAC and Linear
  (``eval_online_switching``, reset ``if not oid % 4``) and of 2 for the Online Transformer
  (``eval_switching_sgd``, ``switch_every = 2``), each block's people in turn with no reset between them; the
  Online Transformer, as theirs, forgets its data at each new person and fine-tunes only after each person's
  first episode (``adapt.ot_finetune=first_episode``, their update_counter 10000).
* ``ot_acting`` (adaptation, the Online Transformer): ours ``live`` (psi on the live history at every
  decision); theirs ``step_table`` (``adapt.ot_acting=step_table``; ``eval_online_sgd`` and
  ``eval_switching_sgd``: a theta_hat per step index, their ``pref_recon[i]``, which is psi's output at the
  decisions of the first episode after a reset and, after every fine-tuning, the mean of the fine-tuned model's
  outputs over the buffered decisions at that step index; psi runs at no other decision).
* ``theta_index`` (adaptation, Linear and BLR-HAC in the stationary run): ours ``person`` (one theta_hat per
  person, as the paper's text describes); theirs ``step`` (``adapt.theta_index=step``; ``eval_online`` keeps
  ``pref_recon[i]`` per step index i of the episode: the decision at step i acts with it and its correction
  moves it alone, so each estimate learns from one correction per episode). Their switching evaluator keeps one
  theta_hat (``pref_recon[0, -1]``), so the nonstationary run keeps ours.
* ``stationary_schedule`` (adaptation, every method's stationary run): ours ``person`` (every person starts from
  the pretrained psi); theirs ``pairs`` (``adapt.stationary_schedule=pairs``): ``eval_online`` and
  ``eval_online_sgd`` reload the model and ``pref_recon`` only every ``reload_every`` = 2 people, so the people,
  in a random order, come in pairs and the second of each continues from the first's theta_hat (and, for the
  Online Transformer, its fine-tuned weights and table) with no warm-up of its own.
* ``finetune_loss`` (adaptation, every fine-tuning of psi at test time: the Online Transformer's, BLR-HAC's
  ``authors`` warm start): ours ``bc_mean`` (the BC cross-entropy over the vacant locations, the mean over the
  decisions, eval mode); theirs ``authors_sum`` (``adapt.finetune_loss=authors_sum``; ``evaluators.py``'s
  ``loss_fn[1] = nn.CrossEntropyLoss(reduction='sum')`` on the placed object's theta row after ``model.train()``:
  summed over the buffered decisions, over all L locations, with psi's dropout on). A sum's step is the mean's
  times the number of decisions, so the study sweeps the learning rate under each loss a run uses, on the eval
  split as ours (``ot_lr_sweep.csv``'s ``finetune_loss`` column).
* ``theta_loss`` (how a theta head is pretrained: Table 1's prior rows, the psi of BLR-HAC and the Online
  Transformer): ours ``bc`` (the BC cross-entropy of the window's decision over the vacant locations); theirs
  ``authors_future`` (``trainers.py``'s ``train_step`` with ``policy == 'IRL'``: the summed, unmasked
  cross-entropy of this and the episode's later corrections through the window's theta_hat,
  :class:`~blrhac_rl.objectives.authors_future.AuthorsFutureLoss`). A model trained with it is a model of its own
  (``models/<backbone>-<head>[-<variant>]-authors_future``); the no-prior heads keep the BC loss (theirs is BC
  over their tokens, ``bc_mask``).

Table 1 reads the first three and ``theta_loss``, the adaptation study the padding, the rack and the last eight: under the
authors' rack or padding, BLR-HAC's warm-up and the Online Transformer run a psi trained on it (``adapt.psi_rack``,
``adapt.psi_padding``), shown the rack their generator would write for the episode being played
(:class:`~blrhac_rl.data.live.LiveHistory` given the split's first sequence) and windows padded as theirs are:
at an episode's first decision the simulated person's correction, drawn before the agent acts, is in the window,
as in their replayed episodes. ``protocol=both`` runs ours, the authors' (every option), and each option of the
study alone, so every difference between the two is attributed to an option (the ``protocol`` column of
``zero_shot.csv``, ``adaptation.csv`` and ``adaptation_switch.csv``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .. import checks
from ..agents.base import THETA_INDICES
from ..agents.methods import AgentParams
from ..agents.online_transformer import ACTINGS
from ..agents.per_person import FINETUNE_LOSSES
from ..data.dataset import PADDINGS, RACKS
from ..evaluation.adaptation import STATIONARY_SCHEDULES, SWITCH_SCHEDULES
from ..modules.heads import HEADS
from ..modules.model import ModelConfig
from ..objectives.authors_future import AUTHORS_THETA_LOSS, THETA_LOSSES
from ..registry import Registry

BC_MASKS = ("masked", "unmasked", "tokens")
#: their BC head's outputs: d_all, the width of a row of their data (6 + 100 + 100 + 1 + 1, trainers.py), of which
#: the L location tokens are the labels
AUTHORS_HEAD_OUTPUTS = 208
WARM_STARTS = ("last", "authors")
SWITCH_ALPHAS = ("sweep", "one")
#: the options each study reads (the others leave it as ours)
TABLE1_OPTIONS = ("history_padding", "rack", "bc_mask", "theta_loss")
ADAPT_OPTIONS = (
    "history_padding", "rack", "warm_start", "switch_alpha", "switch_schedule", "ot_acting", "theta_index",
    "stationary_schedule", "finetune_loss", "theta_loss",
)


@dataclass(frozen=True)
class ProtocolOptions:
    """How the models are trained and scored (see the module doc); the defaults are ours."""

    history_padding: str = "left_pad"  #: left_pad (ours) or first_step (the authors'): the models' windows
    rack: str = "episode"  #: episode (ours) or first_sequence (the authors' generator): the rack the models are shown
    bc_mask: str = "masked"  #: masked (ours), unmasked (the authors', over the L locations) or tokens (over their 208 outputs): the no_prior head's softmax and argmax
    warm_start: str = "last"  #: last (ours) or authors (their eval_online / eval_online_switching): BLR-HAC's warm start
    switch_alpha: str = "sweep"  #: sweep (ours: adapt.lr) or one (the authors'): alpha in the nonstationary run
    switch_schedule: str = "partner"  #: partner (ours) or blocks (the authors'): how the nonstationary run meets people
    ot_acting: str = "live"  #: live (ours) or step_table (the authors'): how the Online Transformer acts between its fine-tunings
    theta_index: str = "person"  #: person (ours) or step (the authors' eval_online): Linear's and BLR-HAC's theta_hat in the stationary run, one per person or one per step index
    stationary_schedule: str = "person"  #: person (ours) or pairs (the authors' reload_every 2): how the stationary run meets people
    finetune_loss: str = "bc_mean"  #: bc_mean (ours) or authors_sum (their loss_fn[1] in train mode): how psi is fine-tuned at test time
    theta_loss: str = "bc"  #: bc (ours) or authors_future (their trainers.py IRL loss over the rest of the episode): how a theta head is pretrained

    def __post_init__(self):
        checks.choice(self.history_padding, "protocol.history_padding", PADDINGS)
        checks.choice(self.rack, "protocol.rack", RACKS)
        checks.choice(self.bc_mask, "protocol.bc_mask", BC_MASKS)
        checks.choice(self.warm_start, "protocol.warm_start", WARM_STARTS)
        checks.choice(self.switch_alpha, "protocol.switch_alpha", SWITCH_ALPHAS)
        checks.choice(self.switch_schedule, "protocol.switch_schedule", SWITCH_SCHEDULES)
        checks.choice(self.ot_acting, "protocol.ot_acting", ACTINGS)
        checks.choice(self.theta_index, "protocol.theta_index", THETA_INDICES)
        checks.choice(self.stationary_schedule, "protocol.stationary_schedule", STATIONARY_SCHEDULES)
        checks.choice(self.finetune_loss, "protocol.finetune_loss", FINETUNE_LOSSES)
        checks.choice(self.theta_loss, "protocol.theta_loss", THETA_LOSSES)

    def params(self, params: AgentParams, setting: str) -> AgentParams:
        """The agents' settings of one adaptation setting under these options (``params``: ours)."""
        changes = {}
        if self.warm_start == "authors":
            changes["warm_start_init"] = "authors_sum" if setting == "nonstationary" else "authors"
        if self.switch_alpha == "one" and setting == "nonstationary":
            changes["lr"] = 1.0
        if self.switch_schedule == "blocks" and setting == "nonstationary":
            changes.update(switch_schedule="blocks", ot_finetune="first_episode")
        if self.rack != "episode":
            changes["psi_rack"] = self.rack
        if self.history_padding != "left_pad":
            changes["psi_padding"] = self.history_padding
        if self.ot_acting != "live":
            changes["ot_acting"] = self.ot_acting
        if self.theta_index != "person" and setting == "stationary":
            changes["theta_index"] = self.theta_index
        if self.stationary_schedule != "person" and setting == "stationary":
            changes["stationary_schedule"] = self.stationary_schedule
        if self.finetune_loss != "bc_mean":
            changes["finetune_loss"] = self.finetune_loss
        if self.theta_loss != "bc":
            changes["psi_pretraining"] = self.theta_loss
        return dataclasses.replace(params, **changes) if changes else params

    def pretraining_loss(self, head: str, loss: str = "bc") -> str:
        """The pretraining loss (``PretrainConfig.loss``) of a model with ``head`` that a study lists as ``loss``
        (a spec; the studies' default ``bc``) under these options: the head's own where it has one
        (``prior_bayes``: ``marginal``); for ``bc``, the authors' theta loss for a theta head under theirs, else
        BC; any other loss as it is (an ablation's: ``bc_smooth@epsilon=0.1``)."""
        own = getattr(HEADS[head], "pretraining_loss", None)
        if own:
            return own
        if loss != "bc":
            return loss
        return self.theta_loss if HEADS[head].produces_theta else "bc"

    def model(self, model: ModelConfig) -> ModelConfig:
        """``model`` trained and scored under these options."""
        theta = HEADS[model.head].produces_theta
        masked = self.bc_mask == "masked" or theta
        outputs = AUTHORS_HEAD_OUTPUTS if self.bc_mask == "tokens" and not masked else 0
        return dataclasses.replace(
            model, history_padding=self.history_padding, rack=self.rack, mask_occupied=masked, head_outputs=outputs,
        )


#: Protocols by name: ``ours``, ``authors`` (every option), then one per option alone (``authors_<field>``).
PROTOCOLS: Registry[ProtocolOptions] = Registry("protocol")
PROTOCOLS.register("ours", ProtocolOptions())
AUTHORS = ProtocolOptions(
    history_padding="first_step", rack="first_sequence", bc_mask="unmasked", warm_start="authors", switch_alpha="one",
    switch_schedule="blocks", ot_acting="step_table", theta_index="step", stationary_schedule="pairs",
    finetune_loss="authors_sum", theta_loss=AUTHORS_THETA_LOSS,
)
PROTOCOLS.register("authors", AUTHORS)
for _field in dataclasses.fields(ProtocolOptions):
    PROTOCOLS.register(f"authors_{_field.name}", ProtocolOptions(**{_field.name: getattr(AUTHORS, _field.name)}))
PROTOCOLS.register("authors_bc_tokens", ProtocolOptions(bc_mask="tokens"))
#: ``protocol=both``: ours, the authors', and each of their options alone.
BOTH = "both"


def expand_protocol(name: str, options=None) -> list[str]:
    """The protocols a ``protocol=`` value runs, ours first. ``both``: ours, the authors' and each option of
    ``options`` alone (default: every option); one protocol name is itself."""
    if name == BOTH:
        fields = [f.name for f in dataclasses.fields(ProtocolOptions)] if options is None else list(options)
        return ["ours", "authors", *[f"authors_{field}" for field in fields]]
    PROTOCOLS.check(name, "protocol")
    return [name]
