"""Is quick scale the cause? Table 1 as the training budget grows (issue 16, item 4).

Each budget is a whole zero-shot study (:func:`~blrhac_rl.studies.table1.run_zero_shot_study`) in
``<out_dir>/<budget>/``, so each reuses what it already trained:

* ``quick``: the config as given;
* ``steps_4x``: 4 x ``train.max_steps`` (and 4 x the patience, so early stopping does not undo it);
* ``paper_data``: the paper's people and episodes per split (``scale=paper``: train 1000 x 1000);
* ``wide``: ``model.d_model=64`` (the authors' 256 x 10 layers does not fit a CPU budget).

``scale_curve.csv`` holds every budget's Table 1 rows (test split, zero-shot regime) with a ``budget`` column,
and three reference rows per budget computed from theta: ``random`` (uniform over vacant locations),
``population_mean`` (the mean train theta) and ``mode_oracle`` (each person's true mode centre, argmax over
vacant locations). ``scale_curve_<env>.png``: accuracy against budget per model, the paper's number as a
dashed line in the model's colour, the references in grey.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import torch

from .. import keys
from ..evaluation.zero_shot import Policy, evaluate_policy, summary_row
from ..modules.bilinear import bilinear_logits
from ..population import make_population
from ..registry import Registry
from ..report.scale_curve import scale_curve_figures, scale_curve_markdown
from ..report.tables import write_csv, write_text
from ..training.pretrain import make_dataset
from . import layout
from .config import ScaleCurveConfig, ZeroShotConfig
from .table1 import run_zero_shot_study

#: budget name -> the config of that budget's zero-shot study, from the curve's own
BUDGETS: Registry[Callable[[ScaleCurveConfig], dict]] = Registry("budget")
BUDGETS.register("quick", lambda cfg: {})
BUDGETS.register("steps_4x", lambda cfg: {"train": dataclasses.replace(
    cfg.train, max_steps=4 * cfg.train.max_steps, patience=4 * cfg.train.patience)})
BUDGETS.register("paper_data", lambda cfg: {"scale": "paper"})
BUDGETS.register("wide", lambda cfg: {"model": dataclasses.replace(cfg.model, d_model=64)})

COLUMNS = ("budget", "protocol", "env", "backbone", "head", "accuracy_choice", "choice_ci_low", "choice_ci_high",
           "accuracy", "people", "loss")


def mode_oracle_policy(centres: torch.Tensor) -> Policy:
    """The bilinear argmax policy of each decision's person's true mode centre (O, L): the best a model that
    knew the person's mode, and nothing of their own deviation from it, could do."""

    def policy(batch) -> torch.Tensor:
        theta = centres.to(batch.device)[batch[keys.MODE_ID]]
        return bilinear_logits(theta, batch[keys.OBJECT], batch[keys.ACTION_MASK])

    return policy


def budget_config(cfg: ScaleCurveConfig, budget: str):
    """The zero-shot study of one budget, in ``<out_dir>/<budget>``."""
    shared = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(ZeroShotConfig)}
    return ZeroShotConfig(**{**shared, **BUDGETS[budget](cfg), "out_dir": str(Path(cfg.out_dir) / budget)})


def run_scale_curve(cfg: ScaleCurveConfig) -> list[dict]:
    """Every budget's Table 1 (trained or reused) and the references; writes scale_curve.csv/.md and a figure
    per env into ``cfg.out_dir``."""
    out_dir = Path(cfg.out_dir)
    rows = []
    for budget in cfg.budgets:
        study = budget_config(cfg, budget)
        table = run_zero_shot_study(study)
        for row in table:
            if row["split"] == "test" and row["regime"] == "zero_shot":
                rows.append({"budget": budget, **{c: row[c] for c in COLUMNS if c != "budget"}})
        for preset in study.presets:
            dataset = make_dataset(study, layout.data_dir(study.out_dir, preset.name), preset)
            population = make_population(preset, study.seed)
            per_person = evaluate_policy(mode_oracle_policy(population.centres), dataset["test"], "zero_shot",
                                         study.model.history, seed=study.seed)
            for protocol in study.protocols:
                oracle = summary_row(preset.name, "mode_oracle", "-", "test", "zero_shot", per_person, protocol)
                rows.append({"budget": budget, **{c: oracle[c] for c in COLUMNS if c != "budget"}})
    write_csv(out_dir / "scale_curve.csv", rows, COLUMNS)
    write_text(out_dir / "scale_curve.md", scale_curve_markdown(rows))
    scale_curve_figures(rows, out_dir)
    return rows
