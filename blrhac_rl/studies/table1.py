"""The zero-shot study behind Table 1: every backbone x head per env, trained or reused, plus reference rows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from .. import keys
from ..checkpoint import load_checkpoint, load_model, model_signature
from ..data import Dataset
from ..errors import OutDirError
from ..evaluation.zero_shot import REGIMES, TABLE_COLUMNS, TEST_SPLITS, evaluate_policy, fixed_theta_policy, random_reference, summary_row, zero_shot_rows, zero_shot_scorer
from ..parallel import intra_op_threads, resolve_workers, run_jobs
from ..modules.backbones import BACKBONES
from ..population import make_population
from ..presets import Preset
from ..report.table1 import zero_shot_markdown
from ..report.tables import write_csv, write_text
from ..training.config import ExperimentConfig, PretrainConfig
from ..training.logger import Loggers
from ..training.pretrain import make_dataset, pretrain
from . import layout
from .config import ZeroShotConfig
from .protocols import PROTOCOLS


def pretrain_config(
    cfg: ExperimentConfig, preset: Preset, backbone: str, head: str, padding: str | None = None
) -> PretrainConfig:
    """The pretraining run of one backbone x head inside a study's out_dir (see :mod:`.layout`), on windows
    padded by ``padding`` (default: the config's ``model.history_padding``)."""
    shared = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ExperimentConfig)}
    padding = padding or cfg.model.history_padding
    model = dataclasses.replace(cfg.model, backbone=backbone, head=head, history_padding=padding)
    return PretrainConfig(
        **{**shared, "env": preset, "model": model},
        data_dir=str(layout.data_dir(cfg.out_dir, preset.name)),
        out_dir=str(layout.model_dir(cfg.out_dir, preset.name, backbone, head, padding)),
    )


def train_or_reuse(cfg: PretrainConfig) -> dict[str, Any]:
    """metrics.json of the run: reused when it matches, resumed when interrupted, trained otherwise."""
    metrics = Path(cfg.out_dir) / "metrics.json"
    if metrics.is_file():
        signature = model_signature(cfg.preset, cfg.model)
        stored = json.loads(metrics.read_text())
        if stored.get("signature") != signature:
            raise OutDirError(f"out_dir: {metrics} belongs to another model config; choose another out_dir")
        load_checkpoint(Path(cfg.out_dir) / "best.pt", expected_signature=signature)  # the reused rows are its rows
        return stored
    resumed = dataclasses.replace(cfg, resume=(Path(cfg.out_dir) / "last.pt").exists())
    scorer = zero_shot_scorer(cfg.preset.name, cfg.model, cfg.seed, cfg.torch_device, cfg.train.eval_batch)
    return pretrain(resumed, score=scorer)


def pretrain_all(cfg: ExperimentConfig, runs: list[PretrainConfig]) -> list[dict[str, Any]]:
    """:func:`train_or_reuse` of every run (in order), side by side in ``cfg.job_workers`` processes (one progress
    bar over the runs when there are several workers, each run's own otherwise); the backbones listed last in the
    registry (the transformer) start first."""
    todo = [i for i, run in enumerate(runs) if not (Path(run.out_dir) / "metrics.json").is_file()]
    todo.sort(key=lambda i: -BACKBONES.names().index(runs[i].model.backbone))  # heavy first, light ones fill the end
    workers = resolve_workers(cfg.job_workers, len(todo))
    jobs = [dataclasses.replace(runs[i], progress=False) if workers > 1 else runs[i] for i in todo]
    trained = dict(zip(todo, run_jobs(train_or_reuse, jobs, workers, cfg.job_threads, cfg.progress and workers > 1, "pretrain")))
    return [trained[i] if i in trained else train_or_reuse(run) for i, run in enumerate(runs)]


def reference_rows(preset: Preset, dataset: Dataset, seed: int, history: int) -> list[dict]:
    """``random`` and ``population_mean`` rows for both test splits and both regimes (theta policies, which read
    no history and are scored masked: the same under every protocol)."""
    mean_theta = make_population(preset, seed).mean_theta
    rows = []
    for split in TEST_SPLITS:
        for regime in REGIMES:
            rows.append(summary_row(preset.name, "random", "-", split, regime, random_reference(dataset[split], regime)))
            per_person = evaluate_policy(fixed_theta_policy(mean_theta), dataset[split], regime, history, seed=seed)
            rows.append(summary_row(preset.name, "population_mean", "-", split, regime, per_person))
    return rows


def protocol_rows(cfg: ZeroShotConfig, name: str, run: PretrainConfig, metrics: dict, dataset: Dataset) -> list[dict]:
    """One model's Table 1 rows under protocol ``name``: those its pretraining scored, or, where the protocol
    scores it otherwise (unmasked), its best checkpoint scored again."""
    options = PROTOCOLS[name]
    if options.masked or run.model.head != "no_prior":
        return [{**row, "protocol": name} for row in metrics["zero_shot"]]
    model = load_model(Path(run.out_dir) / "best.pt", run.preset, run.model, cfg.torch_device)
    return zero_shot_rows(
        lambda b: model(b)[keys.LOGITS], dataset, run.preset.name, run.model, cfg.seed, cfg.torch_device,
        cfg.train.eval_batch, masked=False, protocol=name,
    )


def run_zero_shot_study(cfg: ZeroShotConfig) -> list[dict]:
    """Train (or reuse) every backbone x head per env, for each padding the protocols need; write
    zero_shot.csv and zero_shot.md into ``cfg.out_dir``, one block of rows per protocol (``protocol`` column)."""
    out_dir = Path(cfg.out_dir)
    datasets = {preset.name: make_dataset(cfg, layout.data_dir(out_dir, preset.name), preset) for preset in cfg.presets}
    paddings = list(dict.fromkeys(PROTOCOLS[name].history_padding for name in cfg.protocols))
    runs = [
        pretrain_config(cfg, p, backbone, head, padding)
        for padding in paddings for p in cfg.presets for backbone in cfg.backbones for head in cfg.heads
    ]
    metrics = pretrain_all(cfg, runs)
    references = {p.name: reference_rows(p, datasets[p.name], cfg.seed, cfg.model.history) for p in cfg.presets}
    rows = []
    with intra_op_threads(cfg.job_threads):
        for name in cfg.protocols:
            padding = PROTOCOLS[name].history_padding
            for preset in cfg.presets:
                for run, m in zip(runs, metrics):
                    if run.preset.name == preset.name and run.model.history_padding == padding:
                        rows += protocol_rows(cfg, name, run, m, datasets[preset.name])
                rows += [{**row, "protocol": name} for row in references[preset.name]]
    write_csv(out_dir / "zero_shot.csv", rows, TABLE_COLUMNS)
    write_text(out_dir / "zero_shot.md", zero_shot_markdown(rows))
    loggers = Loggers(cfg.logger, out_dir, f"zero-shot-{'-'.join(p.name for p in cfg.presets)}-seed{cfg.seed}")
    loggers.log_table("zero_shot/table", TABLE_COLUMNS, [[r[c] for c in TABLE_COLUMNS] for r in rows])
    loggers.close()
    return rows
