"""Typed configs of the recipes, registered with hydra's ConfigStore (the YAML files only set values)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from .evaluation.adaptation_study import AdaptParams
from .logging import LoggerConfig
from .modules.model import AUTHORS, ModelConfig
from .presets import load_preset
from .pretraining import AUTHORS_OPTIM, OptimConfig, TrainConfig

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
class TrainingStudyConfig:
    """Fields shared by every recipe that pretrains psi (pretrain, zero_shot, adapt, reproduce)."""

    env: str = "small"  #: a preset name or YAML path ("all" = small, medium, large where a recipe runs many)
    scale: str = "quick"  #: dataset scale (quick or paper)
    seed: int = 0  #: seeds data, initialisation, batches, dropout and the protocols
    device: str = "auto"  #: auto = CUDA when present, else CPU
    progress: bool = True  #: show progress bars
    model: Any = MISSING  #: model sizes (group: model=small or model=authors)
    optim: Any = MISSING  #: AdamW settings (group: optim=default or optim=authors, batch 640)
    train: TrainConfig = field(default_factory=TrainConfig)  #: steps, evaluation, early stopping
    logger: LoggerConfig = field(default_factory=LoggerConfig)  #: wandb / csv / tensorboard
    defaults: list[Any] = field(default_factory=lambda: [{"model": "small"}, {"optim": "default"}, *HYDRA_DEFAULTS])
    hydra: Any = field(default_factory=lambda: dict(HYDRA_SETTINGS))


def _all_backbones() -> list[str]:
    return ["shallow_linear", "deep_linear", "mlp", "transformer"]


@dataclass
class PretrainConfig(TrainingStudyConfig):
    """recipes/pretrain.py: behaviour-cloning pretraining of one backbone x head (paper Alg. 3)."""

    backbone: str = "transformer"  #: shallow_linear, deep_linear, mlp or transformer
    head: str = "prior"  #: prior (psi outputs theta_hat) or no_prior (psi outputs logits)
    loss: str = "bc"  #: behaviour-cloning loss module, by registry name
    data_dir: str = "results/${env}-${scale}-seed${seed}/data"  #: dataset (generated when missing)
    out_dir: str = "results/${env}-${scale}-seed${seed}/models/${backbone}-${head}"  #: checkpoints, metrics
    resume: bool = False  #: continue an interrupted run from out_dir/last.pt


@dataclass
class ZeroShotConfig(TrainingStudyConfig):
    """recipes/zero_shot.py: Table 1, every backbone x head per env, trained or reused."""

    out_dir: str = "results/zero_shot-${env}-${scale}-seed${seed}"  #: per-env data/ and models/, the tables
    backbones: list[str] = field(default_factory=_all_backbones)  #: psi backbones of the table
    heads: list[str] = field(default_factory=lambda: ["no_prior", "prior"])  #: heads of the table


@dataclass
class AdaptConfig(TrainingStudyConfig):
    """recipes/adapt.py: online adaptation, Linear vs BLR-HAC vs Online Transformer (paper Figs 3-4)."""

    out_dir: str = "results/adapt-${env}-${scale}-seed${seed}"  #: per-env data/ and models/, the tables, figures
    setting: str = "both"  #: stationary, nonstationary or both
    adapt: AdaptParams = field(default_factory=AdaptParams)  #: methods and protocol


@dataclass
class ReproduceConfig(ZeroShotConfig):
    """recipes/reproduce.py: generate, pretrain, Table 1, adaptation, compute, figures and report.md."""

    out_dir: str = "results/reproduce-${env}-${scale}-seed${seed}"  #: everything goes here
    setting: str = "both"  #: adaptation settings: stationary, nonstationary or both
    adapt: AdaptParams = field(default_factory=AdaptParams)  #: methods and protocol


#: Config fields that do not change results; an out_dir may be reused with other values of these.
NON_RESULT_FIELDS = ("out_dir", "device", "progress", "logger", "hydra", "defaults")


def claim_out_dir(out_dir: str | Path, config: dict[str, Any]) -> None:
    """Record ``config`` in ``out_dir/config.json``; refuse an out_dir that holds another config's results."""
    out_dir = Path(out_dir)
    wanted = {k: v for k, v in config.items() if k not in NON_RESULT_FIELDS}
    path = out_dir / "config.json"
    if path.is_file():
        stored = json.loads(path.read_text())
        if stored != wanted:
            diff = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
            raise FileExistsError(
                f"out_dir {out_dir} holds results of another config (differs in {diff}); "
                "choose another out_dir or remove it yourself"
            )
        return
    if out_dir.exists() and any(out_dir.iterdir()):
        raise FileExistsError(f"out_dir {out_dir} is not empty and has no config.json; choose another out_dir")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(".config.json.tmp")
    tmp.write_text(json.dumps(wanted, indent=2, sort_keys=True))
    os.replace(tmp, path)


PAPER_ENVS = ("small", "medium", "large")


def expand_envs(env: str) -> list[str]:
    """``all`` means the paper's three envs; otherwise a comma-separated list of presets (each validated)."""
    envs = list(PAPER_ENVS) if env == "all" else [e for e in env.split(",") if e]
    if not envs:
        raise ValueError("env: expected a preset name, a comma-separated list, or all")
    for name in envs:
        load_preset(name)
    return envs


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="generate", node=GenerateConfig)
    cs.store(group="model", name="small", node=ModelConfig)
    cs.store(group="model", name="authors", node=AUTHORS)
    cs.store(group="optim", name="default", node=OptimConfig)
    cs.store(group="optim", name="authors", node=AUTHORS_OPTIM)
    cs.store(name="pretrain", node=PretrainConfig)
    cs.store(name="zero_shot", node=ZeroShotConfig)
    cs.store(name="adapt", node=AdaptConfig)
    cs.store(name="reproduce", node=ReproduceConfig)
