"""Typed configs of the recipes, registered with hydra's ConfigStore (the YAML files only set values)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from hydra.core.config_store import ConfigStore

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


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="generate", node=GenerateConfig)
