"""Experiment logging through torchrl's loggers: one object fans metrics out to wandb, csv and tensorboard.

wandb runs offline unless the user configures otherwise (``wandb_mode=online`` or ``WANDB_MODE``), so a
laptop without an account still gets a run directory to ``wandb sync`` later. Every run records its whole
resolved config (:func:`logged_config`: ``env`` as named and each preset in full under ``preset``); with
``log_env_packages`` the installed packages go under ``packages`` (torchrl's own option would put them in
``env``, over the config's env), and the run's wandb group and job type say which study it belongs to and what
it is (``LoggerConfig.role``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Sequence

from torchrl.record.loggers import get_logger

from .config import LoggerConfig

#: what a config carries for hydra only, never shown on a dashboard
HYDRA_FIELDS = ("defaults", "hydra")


def logged_config(cfg: Any) -> dict[str, Any]:
    """The whole resolved config as JSON primitives (what a dashboard filters and groups runs by): every field
    but hydra's, ``env`` as the run names it and, for a config with presets, ``preset``: the preset in full (one
    env) or every preset by name."""
    record = {k: v for k, v in json.loads(json.dumps(dataclasses.asdict(cfg), default=str)).items() if k not in HYDRA_FIELDS}
    presets = getattr(cfg, "presets", None)
    if presets:
        plain = {p.name: json.loads(json.dumps(dataclasses.asdict(p), default=str)) for p in presets}
        record["env"] = ",".join(plain)
        record["preset"] = next(iter(plain.values())) if len(plain) == 1 else plain
    return record


def installed_packages() -> dict[str, Any]:
    """The Python runtime and every installed distribution's version (``logger.log_env_packages``)."""
    packages = {d.metadata.get("Name"): d.version for d in metadata.distributions() if d.metadata.get("Name")}
    return {"python": {"version": sys.version, "executable": sys.executable, "platform": platform.platform()},
            "packages": dict(sorted(packages.items()))}


class Loggers:
    """Fan-out over torchrl loggers; metrics keep their ``train/``, ``eval/``, ``time/`` prefixes."""

    def __init__(self, cfg: LoggerConfig, log_dir: str | Path, run_name: str, config: dict[str, Any] | None = None):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.loggers = []
        for backend in cfg.backends:
            if backend == "wandb":
                if cfg.wandb_mode == "disabled":
                    continue
                os.environ.setdefault("WANDB_SILENT", "true")
                extra = {k: v for k, v in (("group", cfg.group), ("job_type", cfg.job_type)) if v}
                if not cfg.log_env_packages:  # nor wandb's own requirements.txt: it reads every installed package
                    extra["settings"] = {"x_save_requirements": False}
                packages = {"packages": installed_packages()} if cfg.log_env_packages else {}
                logger = get_logger(
                    "wandb",
                    logger_name=str(cfg.wandb_dir or self.log_dir),
                    experiment_name=run_name,
                    wandb_kwargs={
                        "offline": os.environ.get("WANDB_MODE", cfg.wandb_mode) != "online",
                        "project": cfg.project,
                        "config": {**(config or {}), **packages},
                        "log_env_packages": False,  # torchrl's would overwrite the config's env
                        **extra,
                    },
                )
            else:
                logger = get_logger(backend, logger_name=str(self.log_dir), experiment_name=run_name)
            self.loggers.append((backend, logger))

    @property
    def wandb_run(self):
        for backend, logger in self.loggers:
            if backend == "wandb":
                return logger.experiment
        return None

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        for _, logger in self.loggers:
            logger.log_metrics({k: float(v) for k, v in metrics.items()}, step=step)

    def log_charts(self, metrics: dict[str, float], step: int) -> None:
        """A study's results as scalars a dashboard charts (wandb, tensorboard), e.g. one series per method over
        episodes (wandb: each series against its own ``<prefix>/step``); the csv backend's record of them is the
        study's CSV."""
        for backend, logger in self.loggers:
            if backend != "csv":
                logger.log_metrics({k: float(v) for k, v in metrics.items()}, step=step)

    def log_table(self, name: str, columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        """A results table: a wandb Table (csv/tensorboard get the CSV file written by the caller)."""
        run = self.wandb_run
        if run is not None:
            import wandb

            run.log({name: wandb.Table(columns=list(columns), data=[list(r) for r in rows])})

    def log_image(self, name: str, path: str | Path) -> None:
        run = self.wandb_run
        if run is not None:
            import wandb

            run.log({name: wandb.Image(str(path))})

    def close(self) -> None:
        for backend, logger in self.loggers:
            if backend == "wandb":
                logger.experiment.finish()
            if backend == "csv":
                _remove_empty_dirs(Path(logger.experiment.log_dir))
        self.loggers = []


def _remove_empty_dirs(root: Path) -> None:
    """TorchRL's CSV logger makes ``scalars/ texts/ videos/`` up front; drop the ones nothing was written to."""
    if not root.is_dir():
        return
    for path in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    if not any(root.iterdir()):
        root.rmdir()
