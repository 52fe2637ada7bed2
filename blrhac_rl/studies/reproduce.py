"""One-command reproduction: datasets, pretraining, Table 1, adaptation, compute, evidence, figures, report.md.

Each stage reuses what already exists for the same config (datasets by manifest, models by checkpoint
signature, tables by file), so an interrupted reproduction continues where it stopped. With ``seeds=[...]``
every seed is a whole reproduction of its own (population, data, models, protocols) in ``<out_dir>/seed<k>/``,
and the report at the top judges every claim over the seeds; a seed whose folder is finished is reused.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from ..population import make_population
from ..report.report import RESULT_FILES, load_results, write_report
from ..report.tables import write_csv
from ..timing import Stopwatch
from ..training.logger import logged_config
from ..training.pretrain import make_dataset
from . import layout
from .adaptation_study import run_adaptation_study
from .config import AdaptConfig, ReproduceConfig
from .evidence import ALPHA_COLUMNS, POPULATION_COLUMNS, SWITCH_COLUMNS, authors_switch_rows, linear_alpha_rows, population_rows
from .table1 import run_zero_shot_study, study_runs

#: Where a reproduction records how long its stages took (``timing.Stopwatch``).
TIMING = "timing.json"


def adapt_config(cfg: ReproduceConfig) -> AdaptConfig:
    """The adaptation stage of a reproduction: the same shared fields, out_dir, setting and methods."""
    names = {f.name for f in dataclasses.fields(AdaptConfig)}
    return AdaptConfig(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name in names})


def reproduce_seed(cfg: ReproduceConfig) -> "Stopwatch":
    """Every stage of one seed into ``cfg.out_dir`` (finished stages are reused); returns how long each took
    (wall seconds per stage, per pretraining and per protocol job), which the caller writes into ``timing.json``
    once the report is done too (a timing is not a result, so it is no CSV)."""
    out_dir = Path(cfg.out_dir)
    clock = Stopwatch()
    with clock("generate"):
        for preset in cfg.presets:
            make_dataset(cfg, layout.data_dir(layout.store(cfg), preset.name), preset)
    if not (out_dir / "zero_shot.csv").is_file():
        with clock("pretrain + Table 1"):
            run_zero_shot_study(cfg)
    jobs = []
    if not all((out_dir / name).is_file() for name in ("adaptation.csv", "adaptation_switch.csv", "compute.csv")):
        with clock("adaptation"):
            jobs = run_adaptation_study(adapt_config(cfg))["timing"]
    if not (out_dir / "evidence_linear_alpha.csv").is_file():
        with clock("evidence"):
            populations, alphas = [], []
            for preset in cfg.presets:
                population = make_population(preset, cfg.seed)
                populations += population_rows(population, cfg.seed)
                alphas += linear_alpha_rows(cfg, preset, population, cfg.adapt, cfg.seed)
            write_csv(out_dir / "evidence_population.csv", populations, POPULATION_COLUMNS)
            write_csv(out_dir / "evidence_linear_alpha.csv", alphas, ALPHA_COLUMNS)
    if "nonstationary" in cfg.settings and not (out_dir / "evidence_authors_switch.csv").is_file():
        with clock("evidence: the authors' switch settings"):
            rows = []
            for preset in cfg.presets:
                checkpoints = {"transformer-prior": layout.best_checkpoint(layout.store(cfg), preset.name, "transformer", "prior")}
                rows += authors_switch_rows(cfg, preset, make_population(preset, cfg.seed), cfg.adapt, cfg.seed, checkpoints)
            write_csv(out_dir / "evidence_authors_switch.csv", rows, SWITCH_COLUMNS)
    pretraining = {}
    for run in dict.fromkeys(run.out_dir for runs in study_runs(cfg).values() for run in runs):
        folder = Path(run)
        if (folder / "metrics.json").is_file():
            seconds = json.loads((folder / "metrics.json").read_text())["train_seconds"]
            pretraining[f"{folder.parent.parent.name}/{folder.name}"] = round(seconds, 2)
    clock.extra.update(pretraining=pretraining, jobs=jobs)
    return clock


def reproduce(cfg: ReproduceConfig) -> Path:
    """Run every stage for ``cfg.env`` (every seed of ``cfg.seeds``) into ``cfg.out_dir``; returns report.md."""
    out_dir = Path(cfg.out_dir)
    start = time.perf_counter()
    decisions = {preset.name: preset.horizon for preset in cfg.presets}
    if cfg.seeds is None:
        clock = reproduce_seed(cfg)
        per_seed = {cfg.seed: load_results(out_dir)}
    else:
        per_seed, clock = {}, Stopwatch()
        for seed in cfg.seeds:
            store = None if cfg.store_dir is None else str(layout.seed_dir(cfg.store_dir, seed))  # one per seed
            one = dataclasses.replace(cfg, seed=seed, seeds=None, out_dir=str(layout.seed_dir(out_dir, seed)), store_dir=store)
            layout.claim_out_dir(one.out_dir, one)
            with clock(f"seed {seed}"):
                seed_clock = reproduce_seed(one)
                per_seed[seed] = load_results(Path(one.out_dir))
                with seed_clock("report"):
                    write_report(one.out_dir, {seed: per_seed[seed]}, f"seed {seed} of a multi-seed reproduction", None,
                                 cfg.adapt.switch_episode, decisions)
                seed_clock.write(Path(one.out_dir) / TIMING)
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
    with clock("report"):
        report = write_report(out_dir, per_seed, header, cfg.logger, params.switch_episode, decisions, logged_config(cfg))
    clock.write(out_dir / TIMING)
    return report


__all__ = ["RESULT_FILES", "adapt_config", "reproduce", "reproduce_seed"]
