"""Typed configs of the studies (Table 1, the adaptation study, reproduce), validated once, passed whole."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import checks
from ..errors import ConfigError
from ..agents.methods import METHODS, AgentParams, method_overrides, method_spec
from ..evaluation.adaptation import (
    AUTHORS_RELOAD_EVERY, SETTINGS, STATIONARY_SCHEDULES, SWITCH_SCHEDULES, SWITCHES, Protocol, check_protocol,
)
from ..evaluation.asking import check_epsilons
from ..evaluation.zero_shot import TEST_SPLITS
from ..modules.backbones import BACKBONES, table1_backbones
from ..modules.heads import HEADS, table1_heads
from ..objectives.bc import BC_LOSSES, loss_fits
from ..training.config import ExperimentConfig, LoggerConfig
from .protocols import ADAPT_OPTIONS, PROTOCOLS, TABLE1_OPTIONS, ProtocolOptions, expand_protocol

#: The split on which settings are chosen (the Online Transformer's lr, a sweep's best per method): never a test split.
SWEEP_SPLIT = "eval"


@dataclass
class AdaptParams(AgentParams):
    """Methods and protocol of the adaptation study (the agents' learning settings: :class:`AgentParams`)."""

    methods: list[Any] = field(
        default_factory=lambda: ["linear", "blrhac", "online_transformer", "blrhac_once", "blrhac_every_step"]
    )  #: any of agents.METHODS (the paper's three, then an ablation and an extension), each also with its own values of the settings it reads, a method of its own: {name:blrhac,update:normalised} (written blrhac@update=normalised)
    episodes: int = 20  #: scored episodes with each person (paper: 20)
    switch_episode: int = 10  #: nonstationary: the last scored episode before the switch
    warmup_episodes: int = 1  #: unscored episodes first, every method acting and learning (authors: 1; CSV episode <= 0)
    switch: str = "random"  #: nonstationary partners: random (a derangement of the split) or cross_mode
    switch_schedule: str = "partner"  #: nonstationary: partner (every person, then their partner) or blocks (the authors': blocks of a method's METHODS block size, people in turn, switch_episode episodes each)
    stationary_schedule: str = "person"  #: stationary: person (every person from the pretrained psi) or pairs (the authors' eval_online / eval_online_sgd, reload_every 2: people in a random order in pairs, the second continuing from the state the first left, with no warm-up; issue 16 fact 11)
    seeds: int = 1  #: protocol seeds, each a stream named ("protocol", k) under seed; >= 2 adds CIs over seeds
    num_people: int = 100  #: test people per split (at most the split's size)
    splits: list[str] = field(default_factory=lambda: list(TEST_SPLITS))  #: splits to run (test, test_far; eval for sweeps that choose settings)
    sweep_people: int = 25  #: eval-split people per learning rate when ot_lr is chosen by the sweep (and per prior precision, and for asking's calibration)
    ask_epsilon: list[float] = field(default_factory=list)  #: target error rates of the placements made when agents ask when unsure (evaluation.asking): each method scored once per value, asking.csv; empty = never ask

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.methods, (list, tuple)) or not self.methods:
            raise ValueError(f"adapt.methods: expected at least one of {METHODS.names()}")
        self.methods = [method_spec(m, f"adapt.methods[{i}]") for i, m in enumerate(self.methods)]
        repeated = sorted({m for m in self.methods if self.methods.count(m) > 1})
        if repeated:
            raise ConfigError(f"adapt.methods: expected distinct methods, got {repeated} more than once")
        own = {f.name: getattr(self, f.name) for f in dataclasses.fields(AgentParams)}
        for i, method in enumerate(self.methods):  # a method's own values must fit the study's others
            try:
                AgentParams(**{**own, **method_overrides(method)})
            except ValueError as err:
                raise ConfigError(f"adapt.methods[{i}] ({method}): {err}") from None
        check_protocol("nonstationary", self.episodes, self.switch_episode)
        checks.integer(self.warmup_episodes, "adapt.warmup_episodes", low=0)
        checks.choice(self.switch, "adapt.switch", SWITCHES)
        checks.choice(self.switch_schedule, "adapt.switch_schedule", SWITCH_SCHEDULES)
        checks.choice(self.stationary_schedule, "adapt.stationary_schedule", STATIONARY_SCHEDULES)
        if self.switch_schedule == "blocks":
            Protocol("nonstationary", self.episodes, self.switch_episode, self.warmup_episodes, block=2)
            if self.switch != "random":
                raise ValueError("adapt.switch: the authors' blocks draw people in a random order; leave adapt.switch=random")
        for name in ("seeds", "num_people", "sweep_people"):
            checks.positive_int(getattr(self, name), f"adapt.{name}")
        self.ask_epsilon = check_epsilons(self.ask_epsilon)
        if self.ask_epsilon and (self.switch_schedule, self.stationary_schedule) != ("partner", "person"):
            raise ValueError("adapt.ask_epsilon: asking is scored under our protocol; leave adapt.switch_schedule=partner "
                             "and adapt.stationary_schedule=person")
        for split in self.splits:
            checks.choice(split, "adapt.splits", [*TEST_SPLITS, SWEEP_SPLIT])
        if self.switch == "cross_mode" and "test_far" in self.splits:
            raise ValueError(
                "adapt.switch: cross_mode needs people of at least 2 modes in every split, but test_far holds the "
                "far mode only; run it with adapt.splits=[test]"
            )

    def protocol(self, setting: str, method: str | None = None) -> Protocol:
        """The protocol of ``setting``; with blocks, nonstationary, that of ``method`` (its block size);
        stationary pairs are blocks of the authors' ``reload_every`` for every method."""
        blocks = self.switch_schedule == "blocks" and setting == "nonstationary"
        if blocks and method is None:
            raise ValueError("adapt.switch_schedule=blocks: the block size is the method's; name the method")
        block = METHODS[method].block if blocks else 0
        if setting == "stationary" and self.stationary_schedule == "pairs":
            block = AUTHORS_RELOAD_EVERY
        return Protocol(setting, self.episodes, self.switch_episode, self.warmup_episodes, self.switch, block)


def check_adapt_protocols(params: AdaptParams, protocol: str) -> None:
    """Every protocol ``protocol=`` runs can run with ``params`` (the authors' blocks need episodes = 2 x
    switch_episode): one error naming the protocol, before any work."""
    for name in expand_protocol(protocol, ADAPT_OPTIONS):
        try:
            PROTOCOLS[name].params(params, "nonstationary")
        except ValueError as err:
            raise ConfigError(f"protocol={protocol} ({name}): {err}") from None


def expand_settings(setting: str) -> list[str]:
    """``both`` means stationary and nonstationary."""
    if setting == "both":
        return list(SETTINGS)
    checks.choice(setting, "setting", [*SETTINGS, "both"])
    return [setting]


@dataclass
class StudyConfig(ExperimentConfig):
    """What every study has beside the experiment's fields: where it keeps its datasets and models."""

    store_dir: str | None = None  #: where <env>/data and <env>/models go (default: out_dir); the jobs of a sweep pointing at one folder share them (+sweep=paper does)

    def __post_init__(self):
        super().__post_init__()
        self.logger = self.logger.for_study(self.out_dir)  # one wandb group and directory for the study's runs


def check_losses(losses, heads) -> list[str]:
    """The canonical specs of a study's ``losses`` (names, specs or {name: ..., setting: ...}), each fitting one
    of ``heads`` at least; ``bc`` stands for each head's own (:meth:`ProtocolOptions.pretraining_loss`)."""
    if not isinstance(losses, (list, tuple)) or not losses:
        raise ConfigError(f"losses: expected a list of pretraining losses (of {BC_LOSSES.names()}), got {losses!r}")
    specs = [BC_LOSSES.spec(loss, f"losses[{i}]") for i, loss in enumerate(losses)]
    repeated = sorted({spec for spec in specs if specs.count(spec) > 1})
    if repeated:
        raise ConfigError(f"losses: expected distinct losses, got {repeated} more than once")
    for spec in specs:
        if not any(loss_fits(ProtocolOptions().pretraining_loss(head, spec), head) for head in heads):
            raise ConfigError(f"losses: {spec} cannot train any of heads={list(heads)}")
    return specs


@dataclass
class ZeroShotConfig(StudyConfig):
    """recipes/zero_shot.py: Table 1, every backbone x head per env, trained or reused."""

    out_dir: str = "results/zero_shot-${env}-${scale}-seed${seed}"  #: per-env data/ and models/, the tables
    backbones: list[Any] = field(default_factory=table1_backbones)  #: psi backbones of the table (the paper's four; authors_linear on request)
    heads: list[Any] = field(default_factory=table1_heads)  #: heads of the table (the paper's two: prior, no_prior)
    protocol: str = "ours"  #: how Table 1 trains and scores: ours, authors (their code's options), one option alone (authors_<option>), or both (all of them; studies.protocols)
    losses: list[Any] = field(default_factory=lambda: ["bc"])  #: pretraining losses, each a block of the table's rows (the loss column): names or {name:...,<setting>:...}, e.g. [bc,{name:bc_smooth,epsilon:0.1}]; bc is each head's own under the protocol (prior_bayes: marginal; the authors': authors_future for the theta heads); a loss that cannot train a head skips it

    def __post_init__(self):
        super().__post_init__()
        self.backbones = [BACKBONES.spec(name, f"backbones[{i}]") for i, name in enumerate(self.backbones)]
        self.heads = [HEADS.spec(name, f"heads[{i}]") for i, name in enumerate(self.heads)]
        self.losses = check_losses(self.losses, self.heads)
        self.protocols = expand_protocol(self.protocol, TABLE1_OPTIONS)
        if self.model.variant:
            raise ValueError(
                f"model.history_padding / model.rack / model.mask_occupied / model.head_outputs: a study sets them per "
                f"protocol ({self.model.variant!r} given); use protocol=authors, authors_history_padding, authors_rack, "
                "authors_bc_mask or authors_bc_tokens instead"
            )


#: the budgets of the scale curve (studies.scale_curve.BUDGETS), in the order its figure draws them
BUDGET_NAMES = ("quick", "steps_4x", "paper_data", "wide")


@dataclass
class ScaleCurveConfig(ZeroShotConfig):
    """recipes/scale_curve.py: Table 1 as the training budget grows (issue 16, item 4), one study per budget."""

    env: str = "small,medium"  #: envs of the curve (the paper's small and medium)
    out_dir: str = "results/scale_curve-${env}-seed${seed}"  #: one zero-shot study per budget in <out_dir>/<budget>
    backbones: list[str] = field(default_factory=lambda: ["shallow_linear", "transformer"])  #: psi backbones of the curve
    budgets: list[str] = field(default_factory=lambda: list(BUDGET_NAMES))  #: any of quick, steps_4x, paper_data, wide

    def __post_init__(self):
        super().__post_init__()
        if not self.budgets:
            raise ValueError(f"budgets: expected at least one of {list(BUDGET_NAMES)}")
        for name in self.budgets:
            checks.choice(name, "budgets", BUDGET_NAMES)
        if not isinstance(self.scale, str) or self.scale != "quick":
            raise ValueError("scale: the curve starts from quick (its paper_data budget is scale=paper); leave it out")
        if self.store_dir is not None:
            raise ConfigError("store_dir: the curve keeps each budget's data and models in <out_dir>/<budget>; leave it out")


@dataclass
class AdaptConfig(StudyConfig):
    """recipes/adapt.py: online adaptation, Linear vs BLR-HAC vs Online Transformer (paper Figs 3-4)."""

    out_dir: str = "results/adapt-${env}-${scale}-seed${seed}"  #: per-env data/ and models/, the tables, figures
    setting: str = "both"  #: stationary, nonstationary or both
    adapt: AdaptParams = field(default_factory=AdaptParams)  #: methods and protocol
    protocol: str = "ours"  #: the agents' settings: ours, authors (every option of studies.protocols read in their code: their psi, warm start, alpha, blocks, acting, step-indexed theta_hat, pairs, fine-tuning loss, theta pretraining loss), one option alone (authors_<option>, e.g. authors_finetune_loss), or both (ours, authors and each option alone)
    compute: bool = True  #: write compute.csv (batch-1 FLOPs and latencies per method); the paper's sweep (+sweep=paper) turns it off, its jobs only choose settings

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.compute, bool):
            raise ConfigError(f"compute: expected true or false, got {self.compute!r}")
        self.settings = expand_settings(self.setting)
        self.protocols = expand_protocol(self.protocol, ADAPT_OPTIONS)
        if "nonstationary" in self.settings:
            check_adapt_protocols(self.adapt, self.protocol)


@dataclass
class ReproduceConfig(ZeroShotConfig):
    """recipes/reproduce.py: generate, pretrain, Table 1, adaptation, compute, figures and report.md."""

    out_dir: str = "results/reproduce-${env}-${scale}-seed${seed}"  #: everything goes here
    setting: str = "both"  #: adaptation settings: stationary, nonstationary or both
    adapt: AdaptParams = field(default_factory=AdaptParams)  #: methods and protocol
    seeds: list[int] | None = None  #: several whole reproductions (data, models, protocols), one per seed, in out_dir/seed<k>/; None = just ``seed``
    headline: bool = True  #: the report's headline: also train and score Table 1's Transformer/prior and ShallowLinear/prior under the authors' protocol and their history padding alone (report.headline; 4 more models, none when protocol=both has them); false leaves them out

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.headline, bool):
            raise ConfigError(f"headline: expected true or false, got {self.headline!r}")
        self.settings = expand_settings(self.setting)
        if "nonstationary" in self.settings:
            check_adapt_protocols(self.adapt, self.protocol)
        if self.seeds is not None:
            seeds = list(self.seeds)
            if not seeds:
                raise ValueError("seeds: expected at least one seed, e.g. seeds=[0,1,2] (or leave it out for seed=N)")
            for value in seeds:
                checks.integer(value, "seeds", low=0)
            repeated = sorted({v for v in seeds if seeds.count(v) > 1})
            if repeated:
                raise ValueError(f"seeds: expected distinct seeds, got {repeated} more than once in {seeds}")
            self.seeds = seeds


@dataclass
class SummarizeConfig:
    """recipes/summarize.py: one summary (summary.csv, summary.md, summary.png) of a multirun's jobs."""

    sweep_dir: str = ""  #: the folder a --multirun run wrote (hydra.sweep.dir)
    logger: LoggerConfig = field(default_factory=LoggerConfig)  #: where the summary table goes (wandb: the sweep's group)

    def __post_init__(self):
        if not str(self.sweep_dir):
            raise ValueError("sweep_dir: expected the folder of a --multirun run, e.g. sweep_dir=results/sweeps/adapt-<time>")

    @property
    def out_dir(self) -> str:
        """What the summary writes into (and the recipe holds): the sweep dir."""
        return self.sweep_dir

    def logger_for(self, sweep_dir: Path) -> LoggerConfig:
        """The logger with the sweep's wandb group (the sweep dir's name) and job type unless configured."""
        return dataclasses.replace(self.logger, group=self.logger.group or Path(sweep_dir).name,
                                   job_type=self.logger.job_type or "summarize")
