"""The adaptation study behind Figs 3-4: every method x split x setting x seed per env, plus the compute
accounting of each method (``compute.csv``)."""

from __future__ import annotations

from pathlib import Path

import torch

from ..agents.methods import METHODS, checkpoint_key, make_agent
from ..evaluation.adaptation import ADAPTATION_COLUMNS, SUMMARY_COLUMNS, adaptation_rows, run_protocol, switch_summary
from ..population import make_population
from ..progress import progress_bar
from ..report.figures import adaptation_figure
from ..report.tables import write_csv
from ..seeding import derive_seed
from ..training.logger import Loggers
from ..training.pretrain import make_dataset
from . import layout
from .accounting import COMPUTE_COLUMNS, compute_row
from .config import AdaptConfig
from .table1 import pretrain_config, train_or_reuse


def pretrain_needed(cfg: AdaptConfig, preset) -> dict[str, Path]:
    """Train (or reuse) the models ``cfg.adapt.methods`` need; their ``best.pt`` by ``"<backbone>-<head>"``."""
    checkpoints = {}
    for backbone, head in sorted({METHODS[m].checkpoint for m in cfg.adapt.methods} - {None}):
        train_or_reuse(pretrain_config(cfg, preset, backbone, head))
        checkpoints[checkpoint_key(backbone, head)] = layout.best_checkpoint(cfg.out_dir, preset.name, backbone, head)
    return checkpoints


def run_adaptation_study(cfg: AdaptConfig) -> dict[str, list[dict]]:
    """Write adaptation.csv, the switch summary, compute.csv and the figures into ``cfg.out_dir``."""
    params, out_dir, device = cfg.adapt, Path(cfg.out_dir), cfg.torch_device
    rows, compute = [], []
    for preset in cfg.presets:
        make_dataset(cfg, layout.data_dir(out_dir, preset.name), preset)
        checkpoints = pretrain_needed(cfg, preset)
        population = make_population(preset, cfg.seed)

        def agent_for(method, batch_size, seed, device):
            return make_agent(
                method, preset, batch_size, params=params, checkpoints=checkpoints, model_config=cfg.model, seed=seed,
                device=device,
            )

        jobs = [(m, s, st) for m in params.methods for s in params.splits for st in cfg.settings]
        for method, split, setting in progress_bar(cfg.progress, iterable=jobs, desc=f"adapt {preset.name}"):
            people = min(params.num_people, len(population[split]))
            per_seed = []
            for k in range(params.seeds):
                run_seed = derive_seed(cfg.seed, "protocol", k)
                agent = agent_for(method, people, derive_seed(run_seed, "agent", method), device)
                per_seed.append(run_protocol(
                    agent, population, split, setting, params.episodes, params.switch_episode,
                    seed=run_seed, device=device, num_people=people,
                ))
            rows += adaptation_rows(preset.name, split, setting, method, torch.stack(per_seed))
        for method in params.methods:
            compute.append(compute_row(method, population, lambda b, m=method: agent_for(m, b, cfg.seed, "cpu"), cfg.seed))
    summary = switch_summary(rows, params.switch_episode) if "nonstationary" in cfg.settings else []
    write_csv(out_dir / "adaptation.csv", rows, ADAPTATION_COLUMNS)
    write_csv(out_dir / "adaptation_switch.csv", summary, SUMMARY_COLUMNS)
    write_csv(out_dir / "compute.csv", compute, COMPUTE_COLUMNS)
    figures = {
        setting: adaptation_figure(rows, setting, out_dir / f"adaptation_{setting}.png", params.switch_episode)
        for setting in cfg.settings
    }
    loggers = Loggers(cfg.logger, out_dir, f"adapt-{'-'.join(p.name for p in cfg.presets)}-seed{cfg.seed}")
    loggers.log_table("adapt/accuracy", ADAPTATION_COLUMNS, [[r[c] for c in ADAPTATION_COLUMNS] for r in rows])
    loggers.log_table("adapt/compute", COMPUTE_COLUMNS, [[r[c] for c in COMPUTE_COLUMNS] for r in compute])
    for setting, path in figures.items():
        loggers.log_image(f"adapt/{setting}", path)
    loggers.close()
    return {"adaptation": rows, "switch": summary, "compute": compute}
