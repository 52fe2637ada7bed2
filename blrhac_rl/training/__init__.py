"""Pretraining: typed configs, the factories, ``train_step`` / ``evaluate`` and the one BC loop."""

from .config import AUTHORS_OPTIM, ExperimentConfig, LoggerConfig, OptimConfig, PretrainConfig, TrainConfig, resolve_device
from .pretrain import evaluate, make_dataset, make_logger, make_loss, make_model, make_optimizer, pretrain, train_step

__all__ = [
    "AUTHORS_OPTIM",
    "ExperimentConfig",
    "LoggerConfig",
    "OptimConfig",
    "PretrainConfig",
    "TrainConfig",
    "evaluate",
    "make_dataset",
    "make_logger",
    "make_loss",
    "make_model",
    "make_optimizer",
    "pretrain",
    "resolve_device",
    "train_step",
]
