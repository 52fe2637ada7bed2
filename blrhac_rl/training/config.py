"""Typed configs of pretraining, validated once in ``__post_init__`` and passed whole.

Hydra builds them from the command line (``blrhac_rl.config`` registers them); Python users construct them
directly. A config that exists is a valid config: nothing downstream re-checks its fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .. import checks
from ..errors import ConfigError
from ..data.dataset import check_rack
from ..data.generate import SCALES, DatasetScale
from ..modules.heads import HEADS
from ..modules.model import ModelConfig
from ..objectives.authors_future import AUTHORS_THETA_LOSS
from ..objectives.bc import BC_LOSSES
from ..parallel import resolve_workers, threads_for
from ..presets import Preset, load_preset
from .distributed import world

LOGGER_BACKENDS = ("wandb", "csv", "tensorboard")
#: train.precision -> autocast dtype
PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}
WANDB_MODES = ("offline", "online", "disabled")


@dataclass
class OptimConfig:
    """AdamW settings (the authors: batch 640, weight decay 1e-4)."""

    lr: float = 1e-3  #: AdamW learning rate
    weight_decay: float = 1e-4  #: AdamW weight decay
    batch_size: int = 128  #: history windows per step (authors: 640)
    grad_clip: float = 1.0  #: max gradient norm (0 = no clipping)

    def __post_init__(self):
        checks.number(self.lr, "optim.lr", low=0, strict=True)
        checks.number(self.weight_decay, "optim.weight_decay", low=0)
        checks.positive_int(self.batch_size, "optim.batch_size")
        checks.number(self.grad_clip, "optim.grad_clip", low=0)


#: The authors' optimiser settings: AdamW, batch 640, weight decay 1e-4 (their learning rate was swept in
#: 1e-3..1e-6 per model and env and is not reported, so the default 1e-3 stays).
AUTHORS_OPTIM = OptimConfig(batch_size=640, weight_decay=1e-4)


@dataclass
class TrainConfig:
    """How long to train and when to evaluate."""

    max_steps: int = 600  #: optimiser steps at most (quick CPU default; paper runs use far more)
    eval_interval: int = 50  #: steps between evaluations on the eval split (and `last` checkpoints)
    eval_windows: int = 1024  #: eval-split decisions scored at every evaluation (a fixed random subset)
    patience: int = 10  #: evaluations without improvement before early stopping
    log_interval: int = 10  #: steps between train/ metric logs
    interrupt_after: int = 0  #: stop as if interrupted after this many steps (0 = never); resume=true continues
    precision: str = "fp32"  #: fp32, or bf16 (autocast of the forward pass; weights and optimiser stay fp32)
    compile: bool = False  #: run the model through torch.compile (inductor; needs a C++ compiler on CPU)
    activation_checkpointing: bool = False  #: recompute transformer blocks in backward: activations of one block at a time, ~1/3 more block FLOPs
    micro_batch: int = 0  #: accumulate gradients over chunks of this many windows (0 = the whole batch): the same step, ~batch/micro_batch less activation memory
    data_on_device: bool = True  #: on a GPU, copy the train split there once when it fits (windows gathered on the GPU)

    def __post_init__(self):
        for name in ("max_steps", "eval_interval", "eval_windows", "patience", "log_interval"):
            checks.positive_int(getattr(self, name), f"train.{name}")
        checks.integer(self.interrupt_after, "train.interrupt_after", low=0)
        checks.integer(self.micro_batch, "train.micro_batch", low=0)
        checks.choice(self.precision, "train.precision", PRECISIONS)
        for name in ("compile", "activation_checkpointing", "data_on_device"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"train.{name}: expected true or false, got {getattr(self, name)!r}")

    @property
    def eval_batch(self) -> int:
        """Windows per evaluation chunk: the micro-batch when set, so evaluating never needs more memory than a
        training step; else 1024."""
        return self.micro_batch or 1024

    @property
    def autocast_dtype(self) -> torch.dtype | None:
        """The autocast dtype of ``precision`` (None: plain fp32)."""
        return PRECISIONS[self.precision]


@dataclass
class LoggerConfig:
    """Where metrics go."""

    backends: list[str] = field(default_factory=lambda: ["wandb", "csv"])  #: any of wandb, csv, tensorboard
    project: str = "blrhac-rl"  #: wandb project
    wandb_mode: str = "offline"  #: offline (default, no account needed), online, or disabled
    log_env_packages: bool = True  #: let wandb record installed packages (torchrl's env metadata and wandb's requirements.txt; tests turn it off)
    group: str | None = None  #: wandb group (reproduce: the out_dir's name, so its runs share one dashboard)
    job_type: str | None = None  #: wandb job type (recipes: the recipe's name, so a sweep's dashboard splits by it)
    wandb_dir: str | None = None  #: where wandb writes its runs (default: each run's own log dir; reproduce: its out_dir)

    def __post_init__(self):
        unknown = sorted(set(self.backends) - set(LOGGER_BACKENDS))
        if unknown:
            raise ConfigError(f"logger.backends: unknown {unknown}; expected some of {list(LOGGER_BACKENDS)}")
        checks.choice(self.wandb_mode, "logger.wandb_mode", WANDB_MODES)


def resolve_device(device: str) -> torch.device:
    """``auto`` means CUDA when present, else CPU; anything else is passed to torch."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError):
        raise ConfigError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}") from None
    if resolved.type not in ("cpu", "cuda"):
        raise ConfigError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}")
    if resolved.type == "cuda" and not (
        torch.cuda.is_available() and (resolved.index is None or resolved.index < torch.cuda.device_count())
    ):
        raise ConfigError(f"device: expected auto, cpu or an available GPU, got {device!r} (no such CUDA device here)")
    return resolved


#: ``env=all`` in the studies: the paper's three envs.
PAPER_ENVS = ("small", "medium", "large")


@dataclass
class ExperimentConfig:
    """Fields shared by every recipe that pretrains psi (pretrain, zero_shot, adapt, reproduce)."""

    env: str = "small"  #: a preset name or YAML path (studies: a comma-separated list, or all = small, medium, large)
    scale: str = "quick"  #: dataset scale (quick or paper; Python callers may pass a DatasetScale)
    seed: int = 0  #: seeds data, initialisation, batches, dropout and the protocols
    device: str = "auto"  #: auto = CUDA when present, else CPU
    progress: bool = True  #: show progress bars
    workers: int = 0  #: processes for a study's independent jobs (pretrainings, protocol runs): 0 = one per core (one for a wide model), 1 = this process; never changes a result
    threads: int = 0  #: intra-op threads per job: 0 = auto (1 for models narrower than 128, which gain nothing from more; torch's default for wider ones)
    model: ModelConfig = field(default_factory=ModelConfig)  #: model sizes (group: model=small or model=authors)
    optim: OptimConfig = field(default_factory=OptimConfig)  #: AdamW settings (group: optim=default or optim=authors)
    train: TrainConfig = field(default_factory=TrainConfig)  #: steps, evaluation, early stopping
    logger: LoggerConfig = field(default_factory=LoggerConfig)  #: wandb / csv / tensorboard

    def __post_init__(self):
        if not isinstance(self.scale, DatasetScale):
            checks.choice(self.scale, "scale", SCALES)
        checks.integer(self.seed, "seed", low=0)
        checks.integer(self.workers, "workers", low=0)
        checks.integer(self.threads, "threads", low=0)
        resolve_device(self.device)
        if isinstance(self.env, Preset):  # a study hands its already-loaded preset to each pretraining run
            self._presets = [self.env]
        else:
            names = list(PAPER_ENVS) if self.env == "all" else [e for e in str(self.env).split(",") if e]
            if not names:
                raise ConfigError("env: expected a preset name, a comma-separated list, or all")
            self._presets = [load_preset(name) for name in names]
        for preset in self._presets:
            if 0 < self.model.head_outputs < preset.num_locations:
                raise ConfigError(
                    f"model.head_outputs: expected 0 or at least the {preset.num_locations} locations of "
                    f"{preset.name}, got {self.model.head_outputs}"
                )
            try:
                check_rack(self.model.rack, preset)
            except ValueError as err:
                raise ConfigError(f"model.{err}") from None

    @property
    def presets(self) -> list[Preset]:
        """The env's presets, loaded once when the config was made."""
        return self._presets

    @property
    def torch_device(self) -> torch.device:
        return resolve_device(self.device)

    @property
    def job_threads(self) -> int:
        """Intra-op threads of each of this run's jobs (see :mod:`blrhac_rl.parallel`)."""
        return threads_for(self.threads, self.model.d_model)

    @property
    def job_workers(self) -> int:
        """Worker processes for the study's jobs: ``workers``, or when 0 one per core, or one when each job
        already uses several threads (a wide model)."""
        if self.workers:
            return self.workers
        return 1 if self.job_threads > 1 else resolve_workers(0)


def run_variant(model: ModelConfig, loss: str) -> str:
    """The suffix of a model's folder in a study: its fidelity fields (``ModelConfig.variant``) and the authors'
    theta loss when it is trained with it (issue 16, fact 14); "" for ours."""
    parts = [model.variant] if model.variant else []
    return "-".join(parts + ([loss] if loss == AUTHORS_THETA_LOSS else []))


@dataclass
class PretrainConfig(ExperimentConfig):
    """recipes/pretrain.py: behaviour-cloning pretraining of one backbone x head (paper Alg. 3)."""

    loss: str = "bc"  #: pretraining loss module, by registry name (objectives.bc.BC_LOSSES): bc, marginal (the prior_bayes head's), authors_future (the authors' theta loss over the rest of the episode, issue 16 fact 14)
    data_dir: str = "results/${env}-${scale}-seed${seed}/data"  #: dataset (generated when missing)
    out_dir: str = "results/${env}-${scale}-seed${seed}/models/${model.backbone}-${model.head}"  #: checkpoints, metrics
    resume: bool = False  #: continue an interrupted run from out_dir/last.pt

    def __post_init__(self):
        super().__post_init__()
        if len(self.presets) != 1:
            raise ConfigError(f"env: pretraining takes one preset, got {self.env!r}")
        BC_LOSSES.check(self.loss, "loss")
        where = world()
        where.share(self.optim.batch_size)
        if self.loss == AUTHORS_THETA_LOSS:
            if not HEADS[self.model.head].produces_theta:
                raise ConfigError(f"loss={self.loss}: trains a theta head; model.head={self.model.head} has none")
            if 0 < self.train.micro_batch < self.optim.batch_size or where.world_size > 1:
                raise ConfigError(
                    f"loss={self.loss}: each offset is normalised by a count over the whole batch (their trainers.py), "
                    "which micro-batches and DDP ranks would each see part of; set train.micro_batch=0 and run one process"
                )

    @property
    def variant(self) -> str:
        """The suffix of the model's folder in a study (:func:`run_variant`)."""
        return run_variant(self.model, self.loss)

    @property
    def preset(self) -> Preset:
        return self.presets[0]
