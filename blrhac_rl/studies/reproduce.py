"""One-command reproduction: datasets, pretraining, Table 1, adaptation, compute, figures and report.md.

Each stage reuses what already exists for the same config (datasets by manifest, models by checkpoint
signature, tables by file), so an interrupted reproduction continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ..report.report import write_report
from ..report.tables import read_csv
from .adaptation_study import run_adaptation_study
from .config import AdaptConfig, ReproduceConfig
from .table1 import run_zero_shot_study

ADAPT_OUTPUTS = ("adaptation.csv", "adaptation_switch.csv", "compute.csv")


def adapt_config(cfg: ReproduceConfig) -> AdaptConfig:
    """The adaptation stage of a reproduction: the same shared fields, out_dir, setting and methods."""
    names = {f.name for f in dataclasses.fields(AdaptConfig)}
    return AdaptConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name in names})


def reproduce(cfg: ReproduceConfig) -> Path:
    """Run every stage for ``cfg.env`` into ``cfg.out_dir`` and return the path of ``report.md``."""
    out_dir = Path(cfg.out_dir)
    start = time.perf_counter()
    if (out_dir / "zero_shot.csv").is_file():
        zero_shot = read_csv(out_dir / "zero_shot.csv")
    else:
        zero_shot = run_zero_shot_study(cfg)
    if all((out_dir / name).is_file() for name in ADAPT_OUTPUTS):
        adaptation, switch, compute = (read_csv(out_dir / name) for name in ADAPT_OUTPUTS)
    else:
        result = run_adaptation_study(adapt_config(cfg))
        adaptation, switch, compute = result["adaptation"], result["switch"], result["compute"]
    params = cfg.adapt
    header = (
        f"envs {', '.join(p.name for p in cfg.presets)} · scale {cfg.scale} · seed {cfg.seed} · "
        f"{len(cfg.backbones)} backbones × {len(cfg.heads)} heads · "
        f"adaptation: {', '.join(params.methods)}, {params.episodes} episodes, switch after {params.switch_episode}, "
        f"{params.seeds} seed(s), update {params.update} (α = {params.lr}), Online Transformer lr {params.ot_lr}. "
        f"This run: {time.perf_counter() - start:.0f} s."
    )
    return write_report(out_dir, zero_shot, adaptation, switch, compute, header)
