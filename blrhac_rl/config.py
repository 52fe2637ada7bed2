"""Typed configs of the recipes, registered with hydra's ConfigStore (the YAML files only set values)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from .logging import LoggerConfig
from .modules.model import AUTHORS, ModelConfig
from .pretraining import OptimConfig, TrainConfig

#: Hydra settings shared by every recipe: run in the current directory (relative paths keep working), write
#: no hydra log/output folders; each recipe writes its own resolved config into its out_dir instead.
HYDRA_DEFAULTS = [
    "_self_",
    {"override hydra/job_logging": "none"},
    {"override hydra/hydra_logging": "none"},
]
HYDRA_SETTINGS = {"run": {"dir": "."}, "output_subdir": None, "job": {"chdir": False}}


@dataclass
class GenerateConfig:
    """recipes/generate.py: demonstration datasets for every split (paper Alg. 2)."""

    env: str = "small"  #: preset name or YAML path
    scale: str = "quick"  #: quick (seconds on a laptop) or paper (paper sizes)
    seed: int = 0  #: seeds the population and every episode
    out_dir: str = "results/${env}-${scale}-seed${seed}/data"  #: dataset directory (created atomically)
    chunk_size: int = 8192  #: episodes run in parallel through the batched env
    device: str = "cpu"  #: where the env runs (cpu, cuda, auto)
    progress: bool = True  #: show a progress bar
    defaults: list[Any] = field(default_factory=lambda: list(HYDRA_DEFAULTS))
    hydra: Any = field(default_factory=lambda: dict(HYDRA_SETTINGS))


def resolve_device(device: str) -> torch.device:
    """``auto`` means CUDA when present, else CPU; anything else is passed to torch."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        return torch.device(device)
    except RuntimeError:
        raise ValueError(f"device: expected auto, cpu, cuda or cuda:N, got {device!r}") from None


@dataclass
class PretrainConfig:
    """recipes/pretrain.py: behaviour-cloning pretraining of one backbone x head (paper Alg. 3)."""

    env: str = "small"  #: preset name or YAML path
    backbone: str = "transformer"  #: shallow_linear, deep_linear, mlp or transformer
    head: str = "prior"  #: prior (psi outputs theta_hat) or no_prior (psi outputs logits)
    loss: str = "bc"  #: behaviour-cloning loss module, by registry name
    scale: str = "quick"  #: dataset scale (quick or paper)
    seed: int = 0  #: seeds data, initialisation, batches and dropout
    data_dir: str = "results/${env}-${scale}-seed${seed}/data"  #: dataset (generated when missing)
    out_dir: str = "results/${env}-${scale}-seed${seed}/models/${backbone}-${head}"  #: checkpoints, metrics
    resume: bool = False  #: continue an interrupted run from out_dir/last.pt
    device: str = "auto"  #: auto = CUDA when present, else CPU
    progress: bool = True  #: show a progress bar
    model: Any = MISSING  #: model sizes (group: model=small or model=authors)
    optim: OptimConfig = field(default_factory=OptimConfig)  #: AdamW settings
    train: TrainConfig = field(default_factory=TrainConfig)  #: steps, evaluation, early stopping
    logger: LoggerConfig = field(default_factory=LoggerConfig)  #: wandb / csv / tensorboard
    defaults: list[Any] = field(default_factory=lambda: [{"model": "small"}, *HYDRA_DEFAULTS])
    hydra: Any = field(default_factory=lambda: dict(HYDRA_SETTINGS))


@dataclass
class ZeroShotConfig:
    """recipes/zero_shot.py: Table 1, every backbone x head per env, trained or reused."""

    env: str = "small"  #: a preset name, or "all" for small, medium and large
    scale: str = "quick"  #: dataset scale (quick or paper)
    seed: int = 0  #: seeds everything
    out_dir: str = "results/zero_shot-${env}-${scale}-seed${seed}"  #: per-env data/ and models/, the tables
    backbones: list[str] = field(default_factory=lambda: ["shallow_linear", "deep_linear", "mlp", "transformer"])
    heads: list[str] = field(default_factory=lambda: ["no_prior", "prior"])
    device: str = "auto"  #: auto = CUDA when present, else CPU
    progress: bool = True  #: show progress bars
    model: Any = MISSING  #: model sizes (group: model=small or model=authors)
    optim: OptimConfig = field(default_factory=OptimConfig)  #: AdamW settings
    train: TrainConfig = field(default_factory=TrainConfig)  #: steps, evaluation, early stopping
    logger: LoggerConfig = field(default_factory=LoggerConfig)  #: wandb / csv / tensorboard
    defaults: list[Any] = field(default_factory=lambda: [{"model": "small"}, *HYDRA_DEFAULTS])
    hydra: Any = field(default_factory=lambda: dict(HYDRA_SETTINGS))


PAPER_ENVS = ("small", "medium", "large")


def expand_envs(env: str) -> list[str]:
    """``all`` means the paper's three envs; otherwise a comma-separated list of presets."""
    return list(PAPER_ENVS) if env == "all" else [e for e in env.split(",") if e]


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="generate", node=GenerateConfig)
    cs.store(group="model", name="small", node=ModelConfig)
    cs.store(group="model", name="authors", node=AUTHORS)
    cs.store(name="pretrain", node=PretrainConfig)
    cs.store(name="zero_shot", node=ZeroShotConfig)
