"""The recipes' hydra configs: the library's typed configs plus hydra's defaults list and run settings,
registered with the ConfigStore (YAML files would only set values). ``OmegaConf.to_object(cfg)`` gives the
validated library config that the recipe passes whole; :func:`recipe` wraps every recipe main: validate
everything, then hold the out_dir's lock for the run, and print our own errors as one line."""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass, field
from typing import Any, Callable

from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from .assistant.config import ExportConfig, ServeConfig, SimulateConfig
from .data.generate import SCALES, expected_manifest
from .errors import ConfigError
from .locks import check_out_dir, hold_out_dir
from .modules.model import AUTHORS, ModelConfig
from .studies.config import AdaptConfig, ReproduceConfig, ZeroShotConfig
from .studies.preflight import check_study
from .training.config import AUTHORS_OPTIM, OptimConfig, PretrainConfig, resolve_device
from . import checks

#: ``_self_`` first, so ``model=authors`` / ``optim=authors`` replace the dataclass defaults; then no hydra
#: log/output folders: each recipe writes its own resolved config into its out_dir.
GROUP_DEFAULTS = ["_self_", {"model": "small"}, {"optim": "default"}]
QUIET = [{"override hydra/job_logging": "none"}, {"override hydra/hydra_logging": "none"}]
HYDRA_SETTINGS = {"run": {"dir": "."}, "output_subdir": None, "job": {"chdir": False}}


def _defaults(groups: bool = True):
    return field(default_factory=lambda: [*(GROUP_DEFAULTS if groups else ["_self_"]), *QUIET])


def _hydra():
    return field(default_factory=lambda: dict(HYDRA_SETTINGS))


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
    defaults: list[Any] = _defaults(groups=False)
    hydra: Any = _hydra()

    def __post_init__(self):
        checks.choice(self.scale, "scale", SCALES)
        checks.integer(self.seed, "seed", low=0)
        checks.positive_int(self.chunk_size, "chunk_size")
        resolve_device(self.device)


@dataclass
class PretrainRecipe(PretrainConfig):
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class ZeroShotRecipe(ZeroShotConfig):
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class AdaptRecipe(AdaptConfig):
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


def seed_tag(seed, seeds) -> str:
    """``seed0`` for one seed, ``seeds0-1-2`` for several: the default out_dir names what it holds."""
    return f"seed{seed}" if seeds is None else "seeds" + "-".join(str(s) for s in seeds)


@dataclass
class ReproduceRecipe(ReproduceConfig):
    out_dir: str = "results/reproduce-${env}-${scale}-${seed_tag:${seed},${seeds}}"  #: everything goes here
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class ServeRecipe(ServeConfig):
    defaults: list[Any] = _defaults(groups=False)
    hydra: Any = _hydra()


@dataclass
class SimulateRecipe(SimulateConfig):
    defaults: list[Any] = _defaults(groups=False)
    hydra: Any = _hydra()


@dataclass
class ExportRecipe(ExportConfig):
    defaults: list[Any] = _defaults(groups=False)
    hydra: Any = _hydra()


#: the assistant's recipes: validated by their own ``__post_init__``, each holding the lock its ``lock()`` names
ASSISTANT_RECIPES = (ServeConfig, SimulateConfig, ExportConfig)


def register_configs() -> None:
    if not OmegaConf.has_resolver("seed_tag"):
        OmegaConf.register_new_resolver("seed_tag", seed_tag)
    cs = ConfigStore.instance()
    cs.store(name="generate", node=GenerateConfig)
    cs.store(group="model", name="small", node=ModelConfig)
    cs.store(group="model", name="authors", node=AUTHORS)
    cs.store(group="optim", name="default", node=OptimConfig)
    cs.store(group="optim", name="authors", node=AUTHORS_OPTIM)
    cs.store(name="pretrain", node=PretrainRecipe)
    cs.store(name="zero_shot", node=ZeroShotRecipe)
    cs.store(name="adapt", node=AdaptRecipe)
    cs.store(name="reproduce", node=ReproduceRecipe)
    cs.store(name="serve", node=ServeRecipe)
    cs.store(name="simulate_clients", node=SimulateRecipe)
    cs.store(name="export_sessions", node=ExportRecipe)


def check_recipe(config) -> None:
    """Everything a recipe's run would find wrong in its config, raised before anything touches the disk."""
    if isinstance(config, GenerateConfig):
        check_out_dir(config.out_dir)
        expected_manifest(config.env, config.scale, config.seed)
    elif isinstance(config, PretrainConfig):
        check_out_dir(config.out_dir)
        check_out_dir(config.data_dir, "data_dir")
        expected_manifest(config.preset, config.scale, config.seed)
    elif isinstance(config, ASSISTANT_RECIPES):
        return  # their __post_init__ checked every field
    else:
        check_study(config)


def fail(err: BaseException) -> None:
    """Exit with one line, ``error: <field>: <what was expected>``, and status 2 (a usage error)."""
    message = " ".join(str(err).split())
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def recipe(task: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """Wrap a recipe main (under ``hydra.main``): the hydra config becomes the validated library config, the
    whole config is checked (:func:`check_recipe`), then ``task(config)`` runs holding ``config.out_dir``'s lock.

    Any ``ValueError`` while validating is a config error (every field check raises one naming the field); while
    running only our own :class:`~blrhac_rl.errors.ConfigError` is, and real crashes keep their tracebacks.
    """

    @functools.wraps(task)
    def main(cfg) -> Any:
        try:
            config = OmegaConf.to_object(cfg)
            check_recipe(config)
        except ValueError as err:
            fail(err)
        try:
            with config.lock() if isinstance(config, ASSISTANT_RECIPES) else hold_out_dir(config.out_dir):
                return task(config)
        except ConfigError as err:
            fail(err)

    return main
