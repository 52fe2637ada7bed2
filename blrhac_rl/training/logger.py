"""Experiment logging through torchrl's loggers: one object fans metrics out to wandb, csv and tensorboard.

wandb runs offline unless the user configures otherwise (``wandb_mode=online`` or ``WANDB_MODE``), so a
laptop without an account still gets a run directory to ``wandb sync`` later.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from torchrl.record.loggers import get_logger

from .config import LoggerConfig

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
                logger = get_logger(
                    "wandb",
                    logger_name=str(cfg.wandb_dir or self.log_dir),
                    experiment_name=run_name,
                    wandb_kwargs={
                        "offline": os.environ.get("WANDB_MODE", cfg.wandb_mode) != "online",
                        "project": cfg.project,
                        "config": config or {},
                        "log_env_packages": cfg.log_env_packages,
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
