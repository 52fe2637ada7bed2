"""The recipes' hydra configs: the library's typed configs plus hydra's defaults list and run settings,
registered with the ConfigStore (YAML files would only set values). ``OmegaConf.to_object(cfg)`` gives the
validated library config that the recipe passes whole; :func:`recipe` wraps every recipe main: validate
everything, then hold the out_dir's lock for the run, and print our own errors as one line.

Sweeps (``--multirun``): hydra's sweep dir is ``results/sweeps/<recipe>-<time>`` (or ``hydra.sweep.dir``), each
job's out_dir is its own folder there, named by the job's overrides that change a result (``hydra.sweep.subdir``;
paths and run settings are left out, :data:`NOT_IN_JOB_NAMES`), unless the command line sets ``out_dir``; the
jobs of one sweep share a wandb group (the sweep dir's name), each run's job type saying what it is
(``pretrain``, ``zero_shot``, ``adapt``, ...). ``hydra/launcher=submitit_local`` / ``submitit_slurm`` carry this project's resource defaults and need
the ``cluster`` extra; ``+sweep=paper`` is the paper's sweep of the online learning rates (adapt.py).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import hashlib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.plugins import Plugins
from hydra.types import RunMode
from omegaconf import OmegaConf

from .agents.methods import ALPHA_SWEEP, OT_LR_SWEEP
from .assistant.config import ExportConfig, ServeConfig, SimulateConfig
from .benchmarks.config import BenchmarkConfig
from .data.generate import SCALES, expected_manifest
from .errors import ConfigError
from .locks import check_out_dir, hold_out_dir
from .modules.model import AUTHORS, AUTHORS_LINEAR, ModelConfig
from .studies.config import AdaptConfig, ReproduceConfig, ScaleCurveConfig, SummarizeConfig, ZeroShotConfig
from .studies.preflight import check_study
from .studies.sweep import check_sweep_dir
from .training.config import AUTHORS_OPTIM, LoggerConfig, OptimConfig, PretrainConfig, loss_tag, resolve_device
from .training.distributed import is_main_process, world
from .training.pretrain import FREE_TRAIN_FIELDS
from . import checks

#: ``_self_`` first, so ``model=authors`` / ``optim=authors`` replace the dataclass defaults; then no hydra
#: log/output folders: each recipe writes its own resolved config into its out_dir.
GROUP_DEFAULTS = ["_self_", {"model": "small"}, {"optim": "default"}]
QUIET = [{"override hydra/job_logging": "none"}, {"override hydra/hydra_logging": "none"}]
#: Overrides that never change a result, left out of a job's folder name (so ``resume=true`` finds the job again),
#: and the paths (a path's slashes in a folder name would nest the sweep's jobs: ``store_dir=/abs/store``).
NOT_IN_JOB_NAMES = [
    "progress", "device", "workers", "threads", "resume", "score", *(f"train.{name}" for name in FREE_TRAIN_FIELDS),
    *(f"logger.{f.name}" for f in dataclasses.fields(LoggerConfig)),
    "store_dir", "data_dir", "out_dir", "sweep_dir",
]
#: A sweep's jobs go under ``results/sweeps/<recipe>-<time>/``, each in a folder named by its overrides (stable
#: across reruns of the same sweep, unlike the job number, so a rerun reuses finished jobs).
HYDRA_SETTINGS = {
    "run": {"dir": "."},
    "sweep": {"dir": "results/sweeps/${hydra.job.name}-${now:%Y-%m-%d_%H-%M-%S}", "subdir": "${job_name:${hydra.job.override_dirname}}"},
    "output_subdir": None,
    "job": {"chdir": False, "config": {"override_dirname": {"exclude_keys": NOT_IN_JOB_NAMES}}},
}


def _defaults(groups: bool = True):
    return field(default_factory=lambda: [*(GROUP_DEFAULTS if groups else ["_self_"]), *QUIET])


def _hydra():
    return field(default_factory=lambda: copy.deepcopy(HYDRA_SETTINGS))


def _multirun() -> bool:
    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def sweep_store() -> str | None:
    """Resolver ``${sweep_store:}``: in a multirun, the sweep dir's hidden ``.store`` folder, where its jobs share
    one dataset and one set of models per env (a summary skips hidden folders); otherwise None (the out_dir)."""
    return str(Path(HydraConfig.get().sweep.dir) / ".store") if _multirun() else None


#: the longest job folder name kept as it is (a file name may hold 255 bytes)
JOB_NAME_BYTES = 200


def job_name(overrides: str) -> str:
    """Resolver ``${job_name:...}``: a job's folder name, its overrides (``hydra.job.override_dirname``); one too
    long for a file name keeps its start and gains a digest of the whole, so it stays unique and stable (a rerun
    with ``resume=true`` finds it)."""
    if len(overrides.encode()) <= JOB_NAME_BYTES:
        return overrides
    digest = hashlib.sha256(overrides.encode()).hexdigest()[:12]
    return f"{overrides.encode()[:JOB_NAME_BYTES - 13].decode(errors='ignore')}-{digest}"


def job_dir(default: str) -> str:
    """Resolver ``${job_dir:<default>}``: in a multirun, this job's own folder in the sweep dir (the sweep dir
    itself never: a sweep without overrides names its job by number); otherwise ``default``."""
    if not _multirun():
        return default
    hydra_cfg = HydraConfig.get()
    return str(Path(hydra_cfg.sweep.dir) / (str(hydra_cfg.sweep.subdir or "") or f"job{hydra_cfg.job.num}"))


def sweep_group() -> str | None:
    """Resolver ``${sweep_group:}``: the sweep dir's name in a multirun (the wandb group of its jobs), else None."""
    return Path(HydraConfig.get().sweep.dir).name if _multirun() else None


def per_job(default: str) -> str:
    """An out_dir default that becomes the job's own folder in a multirun (see :func:`job_dir`)."""
    return f"${{job_dir:'{default}'}}"


def _sweep_logger():
    """The recipes' logger: a sweep's runs share one wandb group (each run's job type says what it is)."""
    return field(default_factory=lambda: LoggerConfig(group="${sweep_group:}"))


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
    out_dir: str = per_job(PretrainConfig.out_dir)  #: checkpoints, metrics (a multirun: the job's folder)
    logger: LoggerConfig = _sweep_logger()  #: wandb / csv / tensorboard
    score: bool = True  #: score the best checkpoint on the test splits at the end (Table 1 rows in metrics.json)
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class ZeroShotRecipe(ZeroShotConfig):
    out_dir: str = per_job(ZeroShotConfig.out_dir)  #: per-env data/ and models/, the tables (a multirun: the job's folder)
    logger: LoggerConfig = _sweep_logger()  #: wandb / csv / tensorboard
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class ScaleCurveRecipe(ScaleCurveConfig):
    out_dir: str = per_job(ScaleCurveConfig.out_dir)  #: one zero-shot study per budget (a multirun: the job's folder)
    logger: LoggerConfig = _sweep_logger()  #: wandb / csv / tensorboard
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


@dataclass
class AdaptRecipe(AdaptConfig):
    out_dir: str = per_job(AdaptConfig.out_dir)  #: per-env data/ and models/, tables, figures (a multirun: the job's folder)
    logger: LoggerConfig = _sweep_logger()  #: wandb / csv / tensorboard
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


def seed_tag(seed, seeds) -> str:
    """``seed0`` for one seed, ``seeds0-1-2`` for several: the default out_dir names what it holds."""
    return f"seed{seed}" if seeds is None else "seeds" + "-".join(str(s) for s in seeds)


@dataclass
class ReproduceRecipe(ReproduceConfig):
    out_dir: str = per_job("results/reproduce-${env}-${scale}-${seed_tag:${seed},${seeds}}")  #: everything goes here
    logger: LoggerConfig = _sweep_logger()  #: wandb / csv / tensorboard
    defaults: list[Any] = _defaults()
    hydra: Any = _hydra()


#: ``pip install`` of what the submitit launchers need (the ``cluster`` extra of pyproject.toml).
CLUSTER_FIX = 'pip install -e ".[cluster]"'
#: The launchers of hydra-submitit-launcher, shipped with this project's defaults when it is installed.
SUBMITIT_LAUNCHERS = ("submitit_local", "submitit_slurm")

try:
    from hydra_plugins.hydra_submitit_launcher.config import LocalQueueConf, SlurmQueueConf
except ImportError:  # the cluster extra is not installed: check_launcher says so
    LocalQueueConf = SlurmQueueConf = None

if SlurmQueueConf is not None:

    @dataclass
    class SlurmLauncher(SlurmQueueConf):
        """``hydra/launcher=submitit_slurm``: one SLURM job per sweep job, sized for paper-scale pretraining."""

        gpus_per_node: int = 1  #: GPUs per job (device=auto then trains on CUDA)
        cpus_per_task: int = 8  #: CPU cores per job (dataset generation, data loading)
        mem_gb: int = 32  #: memory per job in GB (the paper-scale large train split is about 1.5 GB)
        timeout_min: int = 720  #: wall-time limit per job in minutes
        partition: str | None = None  #: SLURM partition (None: the cluster's default)

    @dataclass
    class LocalLauncher(LocalQueueConf):
        """``hydra/launcher=submitit_local``: the sweep's jobs as parallel processes on this machine."""

        gpus_per_node: int = 0  #: GPUs per job (0: the jobs see no GPU; 1 on a GPU machine)
        timeout_min: int = 720  #: wall-time limit per job in minutes


def check_launcher(argv: list[str]) -> None:
    """Refuse ``hydra/launcher=submitit_*`` without the cluster extra, before hydra runs (its own error would not
    name the fix)."""
    for arg in argv:
        group, _, name = arg.lstrip("+~").partition("=")
        if group == "hydra/launcher" and name in SUBMITIT_LAUNCHERS and SlurmQueueConf is None:
            raise ConfigError(
                f"hydra/launcher: {name} needs the cluster extra (hydra-submitit-launcher), which is not installed; "
                f"install it with {CLUSTER_FIX}"
            )


#: ``+sweep=paper`` runs one job per entry (``+paper_trial=<name>``): the online rule's alpha for the linear
#: methods, the Online Transformer's learning rate for it; each method only in the jobs that vary its own setting.
PAPER_TRIALS = {
    **{f"alpha{alpha:g}": {"methods": ["linear", "blrhac"], "lr": alpha} for alpha in ALPHA_SWEEP},
    **{f"ot_lr{lr:.0e}": {"methods": ["online_transformer"], "ot_lr": lr} for lr in OT_LR_SWEEP},
}
#: The paper's sweep: stationary protocol on the eval split (where settings are chosen, as for ``adapt.ot_lr``).
PAPER_SWEEP = {
    "setting": "stationary",
    "compute": False,
    "store_dir": "${sweep_store:}",
    "adapt": {"splits": ["eval"]},
    "hydra": {"sweeper": {"params": {"+paper_trial": ",".join(PAPER_TRIALS)}}},
}


@dataclass
class SummarizeRecipe(SummarizeConfig):
    defaults: list[Any] = _defaults(groups=False)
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


@dataclass
class BenchmarkRecipe(BenchmarkConfig):
    defaults: list[Any] = _defaults(groups=False)
    hydra: Any = _hydra()


#: the assistant's recipes: validated by their own ``__post_init__``, each holding the lock its ``lock()`` names
ASSISTANT_RECIPES = (ServeConfig, SimulateConfig, ExportConfig)


#: Each recipe's config node, by the name its ``hydra.main(config_name=...)`` composes.
RECIPE_CONFIGS = {
    "generate": GenerateConfig, "pretrain": PretrainRecipe, "zero_shot": ZeroShotRecipe,
    "scale_curve": ScaleCurveRecipe, "adapt": AdaptRecipe, "reproduce": ReproduceRecipe,
    "summarize": SummarizeRecipe, "serve": ServeRecipe, "simulate_clients": SimulateRecipe,
    "export_sessions": ExportRecipe, "benchmark": BenchmarkRecipe,
}


def register_configs(*names: str) -> None:
    """Register the config groups and the recipes' configs (``names``; default all of
    :data:`RECIPE_CONFIGS`) with hydra's ConfigStore, and refuse a launcher that is not installed. A recipe
    registers its own config only: each node is a structured config built from its dataclasses, ~30 ms apiece,
    which every command line would pay for every recipe."""
    unknown = [name for name in names if name not in RECIPE_CONFIGS]
    if unknown:
        raise ValueError(f"register_configs: expected recipe names among {sorted(RECIPE_CONFIGS)}, got {unknown}")
    try:
        check_launcher(sys.argv[1:])
    except ConfigError as err:
        fail(err)
    for name, resolver in (("seed_tag", seed_tag), ("job_dir", job_dir), ("sweep_group", sweep_group), ("sweep_store", sweep_store),
                           ("loss_tag", loss_tag), ("job_name", job_name)):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver)
    cs = ConfigStore.instance()
    if SlurmQueueConf is not None:
        # hydra's plugin scan re-runs the plugin's config module (storing its own launcher configs): scan now,
        # then store ours under the same names, so ours win
        Plugins.instance()
        cs.store(group="hydra/launcher", name="submitit_slurm", node=SlurmLauncher, provider="blrhac_rl")
        cs.store(group="hydra/launcher", name="submitit_local", node=LocalLauncher, provider="blrhac_rl")
    cs.store(group="sweep", name="paper", node=PAPER_SWEEP, package="_global_")
    for name, adapt in PAPER_TRIALS.items():
        cs.store(group="paper_trial", name=name, node={"adapt": adapt}, package="_global_")
    cs.store(group="model", name="small", node=ModelConfig)
    cs.store(group="model", name="authors", node=AUTHORS)
    cs.store(group="model", name="authors_linear", node=AUTHORS_LINEAR)
    cs.store(group="optim", name="default", node=OptimConfig)
    cs.store(group="optim", name="authors", node=AUTHORS_OPTIM)
    for name in names or RECIPE_CONFIGS:
        cs.store(name=name, node=RECIPE_CONFIGS[name])


def check_recipe(config) -> None:
    """Everything a recipe's run would find wrong in its config, raised before anything touches the disk."""
    if isinstance(config, GenerateConfig):
        check_out_dir(config.out_dir)
        expected_manifest(config.env, config.scale, config.seed)
    elif isinstance(config, PretrainConfig):
        if is_main_process():  # under torchrun rank 0 holds the locks; the other ranks never take them
            check_out_dir(config.out_dir)
            check_out_dir(config.data_dir, "data_dir")
        expected_manifest(config.preset, config.scale, config.seed)
    elif isinstance(config, SummarizeConfig):
        check_sweep_dir(config.sweep_dir)
    elif isinstance(config, ASSISTANT_RECIPES):
        return  # their __post_init__ checked every field
    else:
        if world().distributed:
            raise ConfigError(
                f"torchrun: {type(config).__name__} runs in one process; pretrain each model with "
                "`torchrun ... recipes/pretrain.py` into the study's models/<backbone>-<head> folder first, "
                "then run the study with python: it reuses those checkpoints (docs/scaling.md)"
            )
        check_study(config)


def fail(err: BaseException) -> None:
    """Exit with one line, ``error: <field>: <what was expected>``, and status 2 (a usage error)."""
    message = " ".join(str(err).split())
    print(f"error: {message}", file=sys.stderr)
    sys.exit(2)


def lock_of(config):
    """The lock a recipe holds for its run: the assistant's own (its database or export), else the out_dir's;
    under torchrun only rank 0 holds it (the other ranks of the job write nothing)."""
    if isinstance(config, ASSISTANT_RECIPES):
        return config.lock()
    return hold_out_dir(config.out_dir) if is_main_process() else contextlib.nullcontext()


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
            with lock_of(config):
                return task(config)
        except ConfigError as err:
            fail(err)

    return main
