"""The zero-shot study behind Table 1: every backbone x head per env, trained or reused, plus reference rows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..checkpoint import load_checkpoint, load_model, model_signature, signature_difference
from ..data import Dataset
from ..errors import OutDirError
from ..jsonio import write_json
from ..locks import hold_out_dir
from ..evaluation.zero_shot import REGIMES, TABLE_COLUMNS, TEST_SPLITS, evaluate_policy, fixed_theta_policy, oracle_policy, random_reference, summary_row, zero_shot_scorer
from ..parallel import resolve_workers, run_jobs
from ..modules.backbones import BACKBONES
from ..modules.heads import default_loss
from ..objectives.bc import loss_fits
from ..population import make_population
from ..presets import Preset
from ..registry import spec_name
from ..report import paper
from ..report.table1 import zero_shot_markdown
from ..report.tables import write_csv, write_text
from ..training.config import ExperimentConfig, PretrainConfig, run_variant
from ..training.logger import Loggers, logged_config
from ..training.pretrain import make_dataset, pretrain
from . import layout
from .config import ZeroShotConfig
from .protocols import PROTOCOLS, ProtocolOptions


def pretrain_config(
    cfg: ExperimentConfig, preset: Preset, backbone: str, head: str, options: ProtocolOptions = ProtocolOptions(),
    loss: str = "bc",
) -> PretrainConfig:
    """The pretraining run of one backbone x head in a study's store (its out_dir unless ``store_dir``; see
    :mod:`.layout`), its model under the protocol ``options`` (ours by default), trained with the study's
    ``loss`` (:meth:`~.protocols.ProtocolOptions.pretraining_loss`; a loss of its own names its folder)."""
    shared = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ExperimentConfig)}
    model = options.model(dataclasses.replace(cfg.model, backbone=backbone, head=head))
    loss = options.pretraining_loss(head, loss)
    return PretrainConfig(
        **{**shared, "env": preset, "model": model}, loss=loss,
        data_dir=str(layout.data_dir(layout.store(cfg), preset.name)),
        out_dir=str(layout.model_dir(layout.store(cfg), preset.name, backbone, head, run_variant(model, loss))),
    )


#: the columns a model's stored Table 1 rows must hold to be reused as they are (the others are the study's)
SCORED_COLUMNS = tuple(c for c in TABLE_COLUMNS if c not in ("protocol", "loss"))
#: how long a study waits for another run training the same model (the jobs of a sweep share one store)
PRETRAIN_WAIT_S = 4 * 3600


def train_or_reuse(cfg: PretrainConfig) -> dict[str, Any]:
    """metrics.json of the run: reused when it matches (its best.pt scored again when its rows predate a Table 1
    column), resumed when interrupted, trained otherwise; when another run is training it (a sweep's job beside
    this one), after waiting for that run to finish."""
    metrics = Path(cfg.out_dir) / "metrics.json"
    scorer = zero_shot_scorer(cfg.preset.name, cfg.model, cfg.seed, cfg.torch_device, cfg.train.eval_batch, cfg.loss)
    if not metrics.is_file():
        with hold_out_dir(cfg.out_dir, wait=PRETRAIN_WAIT_S):
            if not metrics.is_file():
                resumed = dataclasses.replace(cfg, resume=(Path(cfg.out_dir) / "last.pt").exists())
                return pretrain(resumed, score=scorer)
    signature = model_signature(cfg.preset, cfg.model, cfg.loss)
    stored = json.loads(metrics.read_text())
    diff = signature_difference(stored.get("signature"), signature, cfg.out_dir, cfg.loss)
    if diff:
        name, have, want = diff
        raise OutDirError(f"out_dir: {metrics} belongs to another model config ({name} is {have!r} there, {want!r} "
                          "here); choose another out_dir")
    best = Path(cfg.out_dir) / "best.pt"
    load_checkpoint(best, expected_signature=signature, loss=cfg.loss)  # the reused rows are its rows
    if all(set(SCORED_COLUMNS) <= set(row) for row in stored["zero_shot"]):
        return stored
    with hold_out_dir(cfg.out_dir, wait=PRETRAIN_WAIT_S):  # scored before a column existed: score it again
        dataset = make_dataset(cfg, cfg.data_dir, cfg.preset)
        stored["zero_shot"], _ = scorer(load_model(best, cfg.preset, cfg.model, cfg.torch_device, loss=cfg.loss), dataset)
        write_json(metrics, stored)
    return stored


def pretrain_all(cfg: ExperimentConfig, runs: list[PretrainConfig]) -> list[dict[str, Any]]:
    """:func:`train_or_reuse` of every run (in order), side by side in ``cfg.job_workers`` processes (one progress
    bar over the runs when there are several workers, each run's own otherwise); the backbones listed last in the
    registry (the transformer) start first."""
    todo = [i for i, run in enumerate(runs) if not (Path(run.out_dir) / "metrics.json").is_file()]
    todo.sort(key=lambda i: -BACKBONES.names().index(spec_name(runs[i].model.backbone)))  # heavy first, light ones fill the end
    workers = resolve_workers(cfg.job_workers, len(todo))
    jobs = [dataclasses.replace(runs[i], progress=False) if workers > 1 else runs[i] for i in todo]
    trained = dict(zip(todo, run_jobs(train_or_reuse, jobs, workers, cfg.job_threads, cfg.progress and workers > 1, "pretrain")))
    return [trained[i] if i in trained else train_or_reuse(run) for i, run in enumerate(runs)]


def reference_rows(preset: Preset, dataset: Dataset, seed: int, history: int) -> list[dict]:
    """``random`` and ``population_mean`` rows for both test splits and both regimes (theta policies, which read
    no history and are scored masked: the same under every protocol); for a population with a ``majority`` theta
    (housekeep) also ``majority`` (the per-object majority choice of the train annotations: the best a person-blind
    policy can do) and ``oracle`` (each person's own theta)."""
    population = make_population(preset, seed)
    policies = {"population_mean": lambda split: fixed_theta_policy(population.mean_theta)}
    if population.majority is not None:
        policies["majority"] = lambda split: fixed_theta_policy(population.majority)
        policies["oracle"] = lambda split: oracle_policy(dataset[split])
    rows = []
    for split in TEST_SPLITS:
        for regime in REGIMES:
            rows.append(summary_row(preset.name, "random", "-", split, regime, random_reference(dataset[split], regime, seed)))
            for name, policy in policies.items():
                per_person = evaluate_policy(policy(split), dataset[split], regime, history, seed=seed)
                rows.append(summary_row(preset.name, name, "-", split, regime, per_person))
    return rows


def study_runs(cfg: ZeroShotConfig, extra: Mapping[str, Sequence[tuple[str, str]]] | None = None) -> dict[str, list[PretrainConfig]]:
    """Every protocol's pretraining runs (per env, loss, backbone and head: a loss that cannot train a head skips
    it, and two that resolve to one run are one), by protocol name; protocols that need the same model share its
    run (the same out_dir). Then those of ``extra`` (the main job's headline): more protocols, each for the
    (backbone, head) cells it names only, with each head's own loss, in the envs the paper reports that cell for
    (the headline sets them beside the paper's numbers; elsewhere there is nothing to set them beside)."""
    out = {}
    for name in cfg.protocols:
        options, runs = PROTOCOLS[name], {}
        for p in cfg.presets:
            for loss in cfg.losses:
                for b in cfg.backbones:
                    for h in cfg.heads:
                        if loss_fits(options.pretraining_loss(h, loss), h):
                            run = pretrain_config(cfg, p, b, h, options, loss)
                            runs.setdefault(run.out_dir, run)
        out[name] = list(runs.values())
    for name, cells in (extra or {}).items():
        if name not in out:
            out[name] = [pretrain_config(cfg, p, b, h, PROTOCOLS[name]) for p in cfg.presets for b, h in cells
                         if paper.table1(p.name, b, h) is not None]
    return out


def run_zero_shot_study(cfg: ZeroShotConfig, extra: Mapping[str, Sequence[tuple[str, str]]] | None = None) -> list[dict]:
    """Train (or reuse) every backbone x head per env, as every protocol needs it; write zero_shot.csv and
    zero_shot.md into ``cfg.out_dir``, one block of rows per protocol (``protocol`` column). ``extra``
    (:func:`study_runs`): the cells of more protocols, whose blocks follow, their models' rows only."""
    out_dir = Path(cfg.out_dir)
    datasets = {preset.name: make_dataset(cfg, layout.data_dir(layout.store(cfg), preset.name), preset) for preset in cfg.presets}
    by_protocol = study_runs(cfg, extra)
    runs = list({run.out_dir: run for runs_ in by_protocol.values() for run in runs_}.values())
    metrics = dict(zip((run.out_dir for run in runs), pretrain_all(cfg, runs)))
    references = {p.name: reference_rows(p, datasets[p.name], cfg.seed, cfg.model.history) for p in cfg.presets}
    rows = []
    for name, runs_ in by_protocol.items():
        for preset in cfg.presets:
            for run in runs_:
                if run.preset.name == preset.name:
                    rows += [{**row, "protocol": name, "loss": run.loss} for row in metrics[run.out_dir]["zero_shot"]]
            if name in cfg.protocols:
                rows += [{**row, "protocol": name} for row in references[preset.name]]
    write_csv(out_dir / "zero_shot.csv", rows, TABLE_COLUMNS)
    write_text(out_dir / "zero_shot.md", zero_shot_markdown(rows))
    loggers = Loggers(cfg.logger.role("zero_shot"), out_dir, f"zero-shot-{'-'.join(p.name for p in cfg.presets)}-seed{cfg.seed}",
                      config=logged_config(cfg))
    loggers.log_charts(cell_metrics(rows), step=0)
    loggers.log_table("zero_shot/table", TABLE_COLUMNS, [[r[c] for c in TABLE_COLUMNS] for r in rows])
    loggers.close()
    return rows


def cell_metrics(rows: list[dict]) -> dict[str, float]:
    """Table 1 as scalars a dashboard charts, one per cell and metric:
    ``zero_shot/<env>/<split>/<regime>/<backbone>-<head>[/<loss>]/<metric>`` (the loss where a row's is not its
    head's own; the protocol first where it is not ours)."""
    out = {}
    for r in rows:
        reference = r["head"] == "-"
        model = r["backbone"] if reference else f"{r['backbone']}-{r['head']}"
        own = reference or r["loss"] == default_loss(r["head"])
        parts = ["zero_shot", *([r["protocol"]] if r["protocol"] != "ours" else []), r["env"], r["split"], r["regime"],
                 model, *([] if own else [r["loss"]])]
        for metric in ("accuracy", "accuracy_choice", "regret"):
            out["/".join([*parts, metric])] = float(r[metric])
    return out
