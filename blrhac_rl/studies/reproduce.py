"""One-command reproduction: datasets, pretraining, Table 1, adaptation, compute, evidence, figures, report.md.

Each stage reuses what already exists for the same config (datasets by manifest, models by checkpoint
signature, tables by file), so an interrupted reproduction continues where it stopped. With ``seeds=[...]``
every seed is a whole reproduction of its own (population, data, models, protocols) in ``<out_dir>/seed<k>/``,
and the report at the top judges every claim over the seeds; a seed whose folder is finished is reused.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ..population import make_population
from ..report.report import RESULT_FILES, load_results, write_report
from ..report.tables import write_csv
from . import layout
from .adaptation_study import run_adaptation_study
from .config import AdaptConfig, ReproduceConfig
from .evidence import ALPHA_COLUMNS, POPULATION_COLUMNS, linear_alpha_rows, population_rows
from .table1 import run_zero_shot_study


def adapt_config(cfg: ReproduceConfig) -> AdaptConfig:
    """The adaptation stage of a reproduction: the same shared fields, out_dir, setting and methods."""
    names = {f.name for f in dataclasses.fields(AdaptConfig)}
    return AdaptConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name in names})


def with_group(cfg: ReproduceConfig, out_dir: Path) -> ReproduceConfig:
    """Every run of one reproduction logs to one wandb group (the out_dir's name) in one wandb directory."""
    logger = dataclasses.replace(
        cfg.logger, group=cfg.logger.group or out_dir.name, wandb_dir=cfg.logger.wandb_dir or str(out_dir)
    )
    return dataclasses.replace(cfg, logger=logger)


def reproduce_seed(cfg: ReproduceConfig) -> None:
    """Every stage of one seed into ``cfg.out_dir`` (finished stages are reused)."""
    out_dir = Path(cfg.out_dir)
    if not (out_dir / "zero_shot.csv").is_file():
        run_zero_shot_study(cfg)
    if not all((out_dir / name).is_file() for name in ("adaptation.csv", "adaptation_switch.csv", "compute.csv")):
        run_adaptation_study(adapt_config(cfg))
    if not (out_dir / "evidence_linear_alpha.csv").is_file():
        populations, alphas = [], []
        for preset in cfg.presets:
            population = make_population(preset, cfg.seed)
            populations += population_rows(population, cfg.seed)
            alphas += linear_alpha_rows(cfg, preset, population, cfg.adapt, cfg.seed)
        write_csv(out_dir / "evidence_population.csv", populations, POPULATION_COLUMNS)
        write_csv(out_dir / "evidence_linear_alpha.csv", alphas, ALPHA_COLUMNS)


def reproduce(cfg: ReproduceConfig) -> Path:
    """Run every stage for ``cfg.env`` (every seed of ``cfg.seeds``) into ``cfg.out_dir``; returns report.md."""
    out_dir = Path(cfg.out_dir)
    start = time.perf_counter()
    cfg = with_group(cfg, out_dir)
    if cfg.seeds is None:
        reproduce_seed(cfg)
        per_seed = {cfg.seed: load_results(out_dir)}
    else:
        per_seed = {}
        for seed in cfg.seeds:
            one = dataclasses.replace(cfg, seed=seed, seeds=None, out_dir=str(layout.seed_dir(out_dir, seed)))
            layout.claim_out_dir(one.out_dir, one)
            reproduce_seed(one)
            per_seed[seed] = load_results(Path(one.out_dir))
            write_report(one.out_dir, {seed: per_seed[seed]}, f"seed {seed} of a multi-seed reproduction", None,
                         cfg.adapt.switch_episode)
    params = cfg.adapt
    header = (
        f"envs {', '.join(p.name for p in cfg.presets)} · scale {cfg.scale} · seeds {', '.join(map(str, per_seed))} · "
        f"{len(cfg.backbones)} backbones × {len(cfg.heads)} heads · adaptation: {', '.join(params.methods)}, "
        f"{params.num_people} people per test split, {params.warmup_episodes} warm-up + {params.episodes} episodes, switch ({params.switch}) after episode "
        f"{params.switch_episode}, {params.seeds} protocol seed(s) per seed, update {params.update} (α = {params.lr}), "
        f"BLR-HAC schedule {params.schedule} (init {params.warm_start_init}), Online Transformer "
        f"{params.sgd_steps} SGD steps on the last K decisions"
        + (f" (minibatch {params.ot_batch})" if params.ot_batch else "")
        + f", lr {params.ot_lr if params.ot_lr is not None else 'chosen on the eval split'}. "
        f"This run: {time.perf_counter() - start:.0f} s."
    )
    return write_report(out_dir, per_seed, header, cfg.logger, params.switch_episode)


__all__ = ["RESULT_FILES", "adapt_config", "reproduce", "reproduce_seed"]
