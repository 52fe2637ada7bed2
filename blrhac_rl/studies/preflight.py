"""Checks a study runs before anything touches the disk: every config it will derive, every preset's counts.

A study builds more configs than the one it was given (one pretraining run per backbone x head and env, the
adaptation stage of a reproduction); each is validated here first, so a bad combination fails in one line
instead of after data were generated and models trained into a claimed out_dir.
"""

from __future__ import annotations

from ..agents.methods import METHODS, psi_loss
from ..data.generate import expected_manifest
from ..locks import check_out_dir
from ..training.config import ExperimentConfig
from .config import ScaleCurveConfig, ZeroShotConfig
from .protocols import PROTOCOLS
from .scale_curve import budget_config
from .table1 import pretrain_config, study_runs


def models_of(cfg: ExperimentConfig) -> list[tuple[str, str]]:
    """The (backbone, head) pairs a study pretrains: Table 1's grid and the adaptation methods' checkpoints."""
    pairs = set()
    if isinstance(cfg, ZeroShotConfig):
        pairs |= {(b, h) for b in cfg.backbones for h in cfg.heads}
    adapt = getattr(cfg, "adapt", None)
    if adapt is not None:
        pairs |= {METHODS[m].checkpoint for m in adapt.methods} - {None}
    return sorted(pairs)


def check_study(cfg: ExperimentConfig) -> None:
    """Raise the first ``ConfigError`` / ``ValueError`` any stage of the study ``cfg`` would raise later."""
    check_out_dir(cfg.out_dir)
    adapt = getattr(cfg, "adapt", None)
    for preset in cfg.presets:
        expected_manifest(preset, cfg.scale, cfg.seed)
        for backbone, head in models_of(cfg):
            for name in getattr(cfg, "protocols", ["ours"]):
                pretrain_config(cfg, preset, backbone, head, PROTOCOLS[name])
        for method in adapt.methods if adapt is not None else []:  # each method's psi, with its own loss
            if METHODS[method].checkpoint is not None:
                pretrain_config(cfg, preset, *METHODS[method].checkpoint, loss=psi_loss(method, adapt))
    if isinstance(cfg, ZeroShotConfig):
        study_runs(cfg)  # every loss x model of Table 1
    if isinstance(cfg, ScaleCurveConfig):
        for budget in cfg.budgets:
            check_study(budget_config(cfg, budget))
