"""One-command reproduction: datasets, pretraining, Table 1, adaptation, compute, figures and report.md.

Each stage reuses what already exists for the same config (datasets by manifest, models by checkpoint
signature, tables by file), so an interrupted reproduction continues where it stopped.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Sequence

from .evaluation.adaptation_study import AdaptParams, run_adaptation_study
from .evaluation.table1 import run_zero_shot_study
from .logging import LoggerConfig
from .modules.model import ModelConfig
from .pretraining import OptimConfig, TrainConfig
from .presets import load_preset
from .report.report import write_report
from .report.tables import read_csv

ADAPT_OUTPUTS = ("adaptation.csv", "adaptation_switch.csv", "compute.csv")


def reproduce(
    envs: Sequence[str],
    out_dir: str | Path,
    model_cfg: ModelConfig,
    params: AdaptParams,
    settings: Sequence[str],
    seed: int = 0,
    scale: str = "quick",
    backbones: Sequence[str] = ("shallow_linear", "deep_linear", "mlp", "transformer"),
    heads: Sequence[str] = ("no_prior", "prior"),
    optim: OptimConfig | None = None,
    train: TrainConfig | None = None,
    logger: LoggerConfig | None = None,
    device="cpu",
    progress: bool = True,
) -> Path:
    """Run every stage for ``envs`` into ``out_dir`` and return the path of ``report.md``."""
    for env in envs:
        load_preset(env)
    out_dir = Path(out_dir)
    start = time.perf_counter()
    if (out_dir / "zero_shot.csv").is_file():
        zero_shot = read_csv(out_dir / "zero_shot.csv")
    else:
        zero_shot = run_zero_shot_study(
            envs, out_dir, model_cfg, seed=seed, scale=scale, backbones=backbones, heads=heads,
            optim=optim, train=train, logger=logger, device=device, progress=progress,
        )
    if all((out_dir / name).is_file() for name in ADAPT_OUTPUTS):
        adaptation, switch, compute = (read_csv(out_dir / name) for name in ADAPT_OUTPUTS)
    else:
        result = run_adaptation_study(
            envs, out_dir, settings, params, model_cfg, seed=seed, scale=scale, optim=optim, train=train,
            logger=logger, device=device, progress=progress,
        )
        adaptation, switch, compute = result["adaptation"], result["switch"], result["compute"]
    header = (
        f"envs {', '.join(envs)} · scale {scale} · seed {seed} · {len(backbones)} backbones × {len(heads)} heads · "
        f"adaptation: {', '.join(params.methods)}, {params.episodes} episodes, switch after {params.switch_episode}, "
        f"{params.seeds} seed(s), update {params.update} (α = {params.lr}), Online Transformer lr {params.ot_lr}. "
        f"This run: {time.perf_counter() - start:.0f} s."
    )
    return write_report(out_dir, zero_shot, adaptation, switch, compute, header)
