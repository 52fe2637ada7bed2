"""The methods registry: every adaptation method by name, with its agent class, checkpoint and options.

A *method* is what a study, a figure or a table names (``linear``, ``blrhac_once``, ...). Its entry says which
agent class runs it, which pretrained model it needs (``(backbone, head)``, or none), the fixed options that make
it that method (``schedule="once"``, ``init="population"``), and how figures label it. Adding a method is one
:data:`METHODS` entry; configs, studies, accounting and figures read the registry.

``checkpoints`` maps ``"<backbone>-<head>"`` (the model directory names of the studies) or a method name to a
``best.pt``. A checkpoint of another backbone, head, preset or model config is refused with a
:class:`~blrhac_rl.checkpoint.CheckpointError` naming the file and the field.

Population initialisation of the linear learner (``linear_population``): theta_hat starts at what the pretrained
shallow_linear/prior model emits with an *empty history*, i.e. for the window of the very first decision of an
episode. A prior head's theta_hat still depends on that current step (the object a_h being placed and the
remaining counts), so :func:`population_theta` takes row o of theta_hat from the window whose current object is
o (row o is the only row the policy reads when a_h = o), with ``remaining`` = one of every type.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import torch
from tensordict import TensorDict

from .. import checks, keys
from ..checkpoint import CheckpointError, load_model
from ..data.dataset import PADDINGS, RACKS
from ..data.live import LiveHistory
from ..modules.model import ModelConfig
from ..objectives.authors_future import THETA_LOSSES
from ..objectives.online import UPDATE_RULES
from ..presets import Preset
from ..registry import Registry
from .base import THETA_INDICES, Agent
from .bayes import BayesAgent
from .blrhac import SCHEDULES, WARM_START_INITS, BLRHACAgent
from .linear import LinearAgent
from .online_transformer import ACTINGS, FINETUNES, OnlineTransformerAgent
from .per_person import FINETUNE_LOSSES


#: the paper's sweep of the Online Transformer's SGD learning rate
OT_LR_SWEEP = (1e-2, 1e-3, 1e-4, 1e-5)
#: the paper's sweep of the online rule's learning rate alpha (Linear and BLR-HAC)
ALPHA_SWEEP = (1.0, 5.0, 10.0)
#: the prior precisions the posterior methods (blrhac_bayes, blrhac_thompson) choose from on the eval split
PRECISION_SWEEP = (0.03, 0.1, 0.3, 1.0, 3.0)


@dataclass
class AgentParams:
    """How the adapting agents learn (paper: alpha in {1, 5, 10} for the linear rules, the largest kept; lr in
    1e-2..1e-5 for the Online Transformer; 5 SGD steps between episodes)."""

    update: str = "perceptron"  #: online rule of Linear and BLR-HAC (objectives.online.UPDATE_RULES)
    lr: float = 10.0  #: online learning rate alpha of Linear and BLR-HAC
    schedule: str = "warm_start"  #: BLR-HAC schedule of method "blrhac": warm_start (the paper's), once or every_step
    warm_start_init: str = "last"  #: warm_start: base = psi's last output (last), the authors' stationary 5 SGD steps + mean (authors), or their nonstationary sum / (decisions - 1) with no step in the warm-up (authors_sum)
    ot_lr: float | None = None  #: Online Transformer SGD learning rate; None = chosen from OT_LR_SWEEP on the eval split
    sgd_steps: int = 5  #: Online Transformer SGD steps after every episode (authors: 5)
    ot_batch: int = 0  #: Online Transformer decisions per SGD step: 0 = all of the last K (the authors); >0 a random minibatch
    ot_finetune: str = "every_episode"  #: Online Transformer fine-tunes after every_episode or after each person's first_episode only (the authors' switching evaluator)
    ot_acting: str = "live"  #: Online Transformer acts with psi on the live history at every decision (live) or, as the authors' evaluators, with a theta_hat per step index remade after each fine-tuning (step_table; issue 16 fact 10)
    bayes_precision: float | None = None  #: prior precision of blrhac_bayes / blrhac_thompson's posterior; None = chosen from PRECISION_SWEEP on the eval split
    psi_rack: str = "episode"  #: the rack psi is trained on and shown: episode (ours) or first_sequence (the authors' generator, issue 16 fact 8: psi from models/<backbone>-<head>-first_sequence_rack, shown the split's first sequence)
    theta_index: str = "person"  #: Linear and BLR-HAC keep one theta_hat per person (person) or, as the authors' stationary evaluator eval_online, one per step index of the episode, each moved by that step's corrections only (step; issue 16 fact 12)
    finetune_loss: str = "bc_mean"  #: how psi is fine-tuned at test time (the Online Transformer, BLR-HAC's authors warm start): bc_mean (ours: the BC cross-entropy over the vacant locations, mean over the decisions, eval mode) or authors_sum (their loss_fn[1], issue 16 fact 13: summed over the decisions, over all L locations, dropout on; its own lr from the sweep)
    psi_pretraining: str = "bc"  #: the loss psi's theta head was pretrained with: bc (ours) or authors_future (their trainers.py loss over the rest of the episode, issue 16 fact 14: psi from models/<backbone>-<head>[-<variant>]-authors_future)
    psi_padding: str = "left_pad"  #: the windows psi is trained on and shown: left_pad (ours) or first_step (the authors', issue 16 fact 1: in the episode, padded with its first step; psi from models/<backbone>-<head>-first_step, its window of an episode's first decision holds the simulated person's correction)

    def __post_init__(self):
        UPDATE_RULES.check(self.update, "adapt.update")
        checks.learning_rate(self.lr, "adapt.lr", allow_zero=False)
        checks.choice(self.schedule, "adapt.schedule", SCHEDULES)
        checks.choice(self.warm_start_init, "adapt.warm_start_init", WARM_START_INITS)
        if self.ot_lr is not None:
            checks.learning_rate(self.ot_lr, "adapt.ot_lr", allow_zero=False)
        checks.positive_int(self.sgd_steps, "adapt.sgd_steps")
        checks.integer(self.ot_batch, "adapt.ot_batch", low=0)
        checks.choice(self.ot_finetune, "adapt.ot_finetune", FINETUNES)
        checks.choice(self.ot_acting, "adapt.ot_acting", ACTINGS)
        if self.bayes_precision is not None:
            checks.number(self.bayes_precision, "adapt.bayes_precision", low=0, strict=True)
        checks.choice(self.psi_rack, "adapt.psi_rack", RACKS)
        checks.choice(self.psi_padding, "adapt.psi_padding", PADDINGS)
        checks.choice(self.psi_pretraining, "adapt.psi_pretraining", THETA_LOSSES)
        checks.choice(self.theta_index, "adapt.theta_index", THETA_INDICES)
        checks.choice(self.finetune_loss, "adapt.finetune_loss", FINETUNE_LOSSES)
        if self.theta_index == "step" and self.warm_start_init == "authors_sum":
            raise ValueError("adapt.theta_index: warm_start_init=authors_sum is the authors' switching evaluator, "
                             "which keeps one theta_hat per person; use adapt.theta_index=person")

    @property
    def psi_lr(self) -> float:
        """The SGD learning rate of psi fine-tuning (the Online Transformer, BLR-HAC's authors warm start)."""
        if self.ot_lr is None:
            raise ValueError("adapt.ot_lr: not chosen yet; the adaptation study sweeps it on the eval split")
        return self.ot_lr


Builder = Callable[..., Agent]


@dataclass(frozen=True)
class Method:
    """One adaptation method: its agent class, the model it loads, its fixed options and its figure style."""

    agent: type[Agent]  #: the class that runs it
    build: Builder  #: (preset, batch_size, model or None, params, seed, device, **options) -> agent
    checkpoint: tuple[str, str] | None  #: (backbone, head) of the pretrained model it needs, or None
    label: str  #: how figures and reports name it
    color: str | None = None  #: its colour in figures
    options: Mapping[str, Any] = field(default_factory=dict)  #: fixed options passed to ``build``
    group: str = "paper"  #: paper (the paper's methods), ablation or extension: figures and tables group by it
    reads: tuple[str, ...] = ()  #: the AgentParams fields its builder reads: runs whose params agree on these are the same run
    block: int = 4  #: people per block in the authors' switching evaluator (eval_online_switching: 4; eval_switching_sgd: 2)


@torch.no_grad()
def population_theta(model) -> torch.Tensor:
    """theta_hat (O, L) a ``prior``-head model emits with empty history (see the module doc)."""
    if not getattr(model, "produces_theta", False):
        raise ValueError("population_theta: expected a model with head='prior' (it must emit theta_hat)")
    o, l = model.num_objects, model.num_locations
    device = next(model.parameters()).device
    history = LiveHistory(o, model.config.history, o, l, device=device, places=model.places)
    obs = TensorDict(
        {
            keys.OBJECT: torch.arange(o, device=device),
            keys.RACK: torch.zeros((o, model.places.size), dtype=torch.long, device=device),
            keys.REMAINING: torch.ones((o, o), dtype=torch.long, device=device),
            keys.STEP_INDEX: torch.zeros(o, dtype=torch.long, device=device),
        },
        batch_size=[o],
        device=device,
    )
    was_training = model.training
    model.eval()
    theta = model(history.window(obs)).get(keys.THETA_HAT)  # (O, O, L): window of current object o
    model.train(was_training)
    rows = torch.arange(o, device=device)
    return theta[rows, rows].clone()


def _linear(preset, batch_size, model, params, seed, device, init="zeros"):
    init = population_theta(model) if init == "population" else init
    return LinearAgent(preset, batch_size, update=params.update, lr=params.lr, init=init, seed=seed, device=device,
                       theta_index=params.theta_index)


def _blrhac(preset, batch_size, model, params, seed, device, schedule=None, first_sequence=None):
    schedule = schedule or params.schedule
    authors = schedule == "warm_start" and params.warm_start_init == "authors"
    return BLRHACAgent(
        model, batch_size, update=params.update, lr=params.lr, schedule=schedule, seed=seed, device=device,
        init=params.warm_start_init, psi_lr=params.psi_lr if authors else 1e-2, psi_steps=params.sgd_steps,
        first_sequence=first_sequence, theta_index=params.theta_index, psi_loss=params.finetune_loss,
    )


def _bayes(preset, batch_size, model, params, seed, device, thompson=False, learned=False, first_sequence=None):
    if learned:
        return BayesAgent(model, batch_size, prior_precision=None, thompson=thompson, seed=seed, device=device,
                          first_sequence=first_sequence)
    if params.bayes_precision is None:
        raise ValueError("adapt.bayes_precision: not chosen yet; the adaptation study fits it on the eval split")
    return BayesAgent(model, batch_size, prior_precision=params.bayes_precision, thompson=thompson, seed=seed, device=device,
                      first_sequence=first_sequence)


def _online_transformer(preset, batch_size, model, params, seed, device, first_sequence=None):
    return OnlineTransformerAgent(
        model, batch_size, lr=params.psi_lr, sgd_steps=params.sgd_steps, batch_windows=params.ot_batch, seed=seed,
        device=device, finetune=params.ot_finetune, first_sequence=first_sequence, acting=params.ot_acting,
        loss=params.finetune_loss,
    )


TRANSFORMER_PRIOR = ("transformer", "prior")

GROUPS = ("paper", "ablation", "extension")

#: Adaptation methods by name: the paper's three, two ablations and one extension, each labelled as such.
METHODS: Registry[Method] = Registry("method")
LINEAR_READS = ("update", "lr", "theta_index")
#: psi's options (issue 16): a method that runs psi reads both, so a run under the authors' rack or padding is its own
PSI_READS = ("psi_rack", "psi_padding", "psi_pretraining")
BLRHAC_READS = ("update", "lr", "schedule", "warm_start_init", "ot_lr", "sgd_steps", "theta_index", "finetune_loss",
                *PSI_READS)
OT_READS = ("ot_lr", "sgd_steps", "ot_batch", "ot_finetune", "ot_acting", "finetune_loss", *PSI_READS)
METHODS.register("linear", Method(LinearAgent, _linear, None, "Linear (from zeros)", "tab:gray", reads=LINEAR_READS))
METHODS.register("blrhac", Method(BLRHACAgent, _blrhac, TRANSFORMER_PRIOR, "BLR-HAC", "tab:red", reads=BLRHAC_READS))
METHODS.register(
    "online_transformer",
    Method(OnlineTransformerAgent, _online_transformer, TRANSFORMER_PRIOR, "Online Transformer", "tab:blue", reads=OT_READS,
           block=2),
)
METHODS.register(
    "linear_population",
    Method(
        LinearAgent, _linear, ("shallow_linear", "prior"), "Linear (population init)", "tab:olive", {"init": "population"},
        group="ablation", reads=LINEAR_READS,
    ),
)
METHODS.register(
    "blrhac_once",
    Method(
        BLRHACAgent, _blrhac, TRANSFORMER_PRIOR, "BLR-HAC (ψ once)", "tab:orange", {"schedule": "once"}, group="ablation",
        reads=BLRHAC_READS,
    ),
)
METHODS.register(
    "blrhac_every_step",
    Method(
        BLRHACAgent, _blrhac, TRANSFORMER_PRIOR, "BLR-HAC (ψ every step)", "tab:purple", {"schedule": "every_step"},
        group="extension", reads=BLRHAC_READS,
    ),
)


BAYES_READS = ("bayes_precision", *PSI_READS)
METHODS.register(
    "blrhac_bayes",
    Method(BayesAgent, _bayes, TRANSFORMER_PRIOR, "BLR-HAC (Bayes)", "tab:green", group="extension", reads=BAYES_READS),
)
METHODS.register(
    "blrhac_thompson",
    Method(BayesAgent, _bayes, TRANSFORMER_PRIOR, "BLR-HAC (Thompson)", "tab:cyan", {"thompson": True}, group="extension",
           reads=BAYES_READS),
)
METHODS.register(
    "blrhac_alpaca",
    Method(BayesAgent, _bayes, ("transformer", "prior_bayes"), "BLR-HAC (ALPaCA-style)", "tab:brown", {"learned": True},
           group="extension", reads=PSI_READS),
)


def checkpoint_key(backbone: str, head: str) -> str:
    """The model key of ``checkpoints`` maps: ``"<backbone>-<head>"``, also the studies' model directory name."""
    return f"{backbone}-{head}"


def checkpoint_path(method: str, checkpoints: Mapping[str, Any] | None) -> Path:
    """The checkpoint ``method`` needs, looked up by method name, then by ``"<backbone>-<head>"``."""
    backbone, head = METHODS[method].checkpoint
    key = checkpoint_key(backbone, head)
    for name in (method, key):
        if checkpoints and checkpoints.get(name) is not None:
            return Path(checkpoints[name])
    given = sorted(checkpoints) if checkpoints else []
    raise ValueError(
        f"checkpoints: the {method} method needs a {backbone}/{head} checkpoint; pass checkpoints="
        f"{{{key!r}: path/to/best.pt}} (got keys {given})"
    )


def make_agent(
    method: str,
    preset: Preset,
    batch_size: int,
    *,
    params: AgentParams | None = None,
    checkpoints: Mapping[str, str | Path] | None = None,
    model_config: ModelConfig | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    first_sequence: torch.Tensor | None = None,
) -> Agent:
    """The agent of ``method`` (a :data:`METHODS` name) for ``batch_size`` people of ``preset``.

    Only the checkpoint the method needs is read; with ``model_config`` its whole architecture (with the
    method's backbone and head) must match. Under ``params.psi_rack = "first_sequence"`` psi must be a model
    trained on the authors' rack and ``first_sequence`` the locations of the split's first sequence
    (:class:`~blrhac_rl.data.live.LiveHistory`); under ``params.psi_padding = "first_step"`` a model trained
    with the authors' padding.
    """
    entry = METHODS[method]
    params = params if params is not None else AgentParams()
    model = load_method_model(method, preset, checkpoints, model_config, device)
    shown = "psi_rack" in entry.reads  # the methods whose psi reads the rack at test time
    if not shown or params.psi_rack == "episode":
        if first_sequence is not None:
            raise ValueError(f"first_sequence: only a psi under adapt.psi_rack=first_sequence reads one ({method}, "
                             f"psi_rack={params.psi_rack})")
        extra = {}
    else:
        extra = {"first_sequence": first_sequence}
    if shown and model.config.rack != params.psi_rack:
        raise ValueError(f"adapt.psi_rack: {method}'s psi was trained on rack={model.config.rack!r}, the params say "
                         f"{params.psi_rack!r}; load models/<backbone>-<head>-first_sequence_rack for the authors' rack")
    if shown and model.config.history_padding != params.psi_padding:
        raise ValueError(f"adapt.psi_padding: {method}'s psi was trained with history_padding="
                         f"{model.config.history_padding!r}, the params say {params.psi_padding!r}; load "
                         "models/<backbone>-<head>-first_step for the authors' padding")
    return entry.build(preset, batch_size, model, params, seed, device, **entry.options, **extra)


def load_method_model(
    method: str,
    preset: Preset,
    checkpoints: Mapping[str, str | Path] | None = None,
    model_config: ModelConfig | None = None,
    device: str | torch.device = "cpu",
):
    """The pretrained model ``method`` needs (None for a method without one), read from its checkpoint
    (:func:`checkpoint_path`) with ``weights_only=True`` and checked against the preset, the method's backbone
    and head, and ``model_config`` when given: the one loader of the studies and the live assistant."""
    entry = METHODS[method]
    if entry.checkpoint is None:
        return None
    backbone, head = entry.checkpoint
    path = checkpoint_path(method, checkpoints)
    expected = dataclasses.replace(model_config, backbone=backbone, head=head) if model_config else None
    try:
        return load_model(path, preset, expected, device=device, backbone=backbone, head=head)
    except CheckpointError as err:
        raise CheckpointError(f"{method}: expected a {backbone}/{head} checkpoint for preset {preset.name!r}: {err}") from None
