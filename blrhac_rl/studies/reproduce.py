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

from ..data.generate import resolve_scale
from ..population import make_population
from ..report import paper
from ..report.fidelity import OURS, protocol_of
from ..report.headline import HEADLINE_CELLS, HEADLINE_PROTOCOLS
from ..report.report import RESULT_FILES, load_results, write_report
from ..report.tables import read_csv, write_csv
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


def headline_runs(cfg: ReproduceConfig) -> dict[str, list[tuple[str, str]]]:
    """The protocols and (backbone, head) cells the report's headline adds to Table 1 (:mod:`..report.headline`):
    its cells this study trains, under each of its protocols that ``cfg.protocols`` lacks; none with
    ``headline=false``, without our protocol to set them beside, or in a study of envs the paper has no number
    for (the Housekeep presets)."""
    if not cfg.headline or OURS not in cfg.protocols:
        return {}
    cells = [(b, h) for b, h in HEADLINE_CELLS if b in cfg.backbones and h in cfg.heads
             and any(paper.table1(p.name, b, h) is not None for p in cfg.presets)]
    return {name: cells for name in HEADLINE_PROTOCOLS if cells and name not in cfg.protocols}


def zero_shot_done(cfg: ReproduceConfig) -> bool:
    """Whether ``zero_shot.csv`` holds every protocol the run needs (an older one may lack the headline's)."""
    path = Path(cfg.out_dir) / "zero_shot.csv"
    if not path.is_file():
        return False
    present = {protocol_of(r) for r in read_csv(path)}
    return set(cfg.protocols) | set(headline_runs(cfg)) <= present


def reproduce_seed(cfg: ReproduceConfig) -> "Stopwatch":
    """Every stage of one seed into ``cfg.out_dir`` (finished stages are reused); returns how long each took
    (wall seconds per stage, per pretraining and per protocol job), which the caller writes into ``timing.json``
    once the report is done too (a timing is not a result, so it is no CSV)."""
    out_dir = Path(cfg.out_dir)
    clock = Stopwatch()
    with clock("generate"):
        for preset in cfg.presets:
            make_dataset(cfg, layout.data_dir(layout.store(cfg), preset.name), preset)
    if not zero_shot_done(cfg):
        with clock("pretrain + Table 1"):
            run_zero_shot_study(cfg, headline_runs(cfg))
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
    for run in dict.fromkeys(run.out_dir for runs in study_runs(cfg, headline_runs(cfg)).values() for run in runs):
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
    scale = resolve_scale(cfg.scale)
    header = (
        f"envs {', '.join(p.name for p in cfg.presets)} · scale {scale.name} · seeds {', '.join(map(str, per_seed))} · "
        f"{len(cfg.backbones)} backbones × {len(cfg.heads)} heads, pretrained on {scale.train.episodes} episodes per "
        f"train person for at most {cfg.train.max_steps} steps of batch {cfg.optim.batch_size} (d_model "
        f"{cfg.model.d_model}, {cfg.model.num_layers} transformer layers) · adaptation: {', '.join(params.methods)}, "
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


__all__ = ["RESULT_FILES", "adapt_config", "headline_runs", "reproduce", "reproduce_seed"]
