"""The adaptation study behind Figs 3-4: every method x split x setting x seed per env, plus the compute
accounting of each method (``compute.csv``).

The Online Transformer's learning rate (and the SGD learning rate of BLR-HAC's ``authors`` warm start) is, unless
``adapt.ot_lr`` is set, chosen per env from the paper's sweep (1e-2 .. 1e-5) on the **eval** split: each
candidate runs the stationary protocol with ``adapt.sweep_people`` eval people, the one with the highest mean
accuracy over the scored episodes is kept (``ot_lr_sweep.csv``). The test splits never inform the choice.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from ..agents.methods import METHODS, OT_LR_SWEEP, checkpoint_key, make_agent
from ..evaluation.adaptation import ADAPTATION_COLUMNS, SUMMARY_COLUMNS, adaptation_rows, run_protocol, switch_summary
from ..population import make_population
from ..progress import progress_bar
from ..report.figures import adaptation_figures
from ..report.tables import write_csv
from ..seeding import derive_seed
from ..training.logger import Loggers
from ..training.pretrain import make_dataset
from . import layout
from .accounting import COMPUTE_COLUMNS, compute_row
from .config import SWEEP_SPLIT, AdaptConfig
from .table1 import pretrain_config, train_or_reuse

SWEEP_COLUMNS = ("env", "ot_lr", "accuracy", "people", "episodes", "chosen")


def pretrain_needed(cfg: AdaptConfig, preset) -> dict[str, Path]:
    """Train (or reuse) the models ``cfg.adapt.methods`` need; their ``best.pt`` by ``"<backbone>-<head>"``."""
    checkpoints = {}
    for backbone, head in sorted({METHODS[m].checkpoint for m in cfg.adapt.methods} - {None}):
        train_or_reuse(pretrain_config(cfg, preset, backbone, head))
        checkpoints[checkpoint_key(backbone, head)] = layout.best_checkpoint(cfg.out_dir, preset.name, backbone, head)
    return checkpoints


def needs_psi_lr(params) -> bool:
    """Whether a method of the study fine-tunes psi (so the SGD learning rate must be known)."""
    return "online_transformer" in params.methods or (
        params.warm_start_init == "authors" and any(
            m == "blrhac" and params.schedule == "warm_start" for m in params.methods
        )
    )


def choose_ot_lr(cfg: AdaptConfig, preset, population, checkpoints) -> tuple[float, list[dict]]:
    """The paper's sweep on the eval split (see the module doc): the chosen lr and the sweep's rows."""
    params = cfg.adapt
    people = min(params.sweep_people, len(population[SWEEP_SPLIT]))
    protocol = params.protocol("stationary")
    seed = derive_seed(cfg.seed, "ot_lr_sweep")
    rows = []
    for lr in progress_bar(cfg.progress, iterable=OT_LR_SWEEP, desc=f"ot_lr sweep {preset.name} (eval)"):
        trial = dataclasses.replace(params, ot_lr=lr)
        agent = make_agent(
            "online_transformer", preset, people, params=trial, checkpoints=checkpoints, model_config=cfg.model,
            seed=derive_seed(seed, "agent"), device=cfg.torch_device,
        )
        result = run_protocol(agent, population, SWEEP_SPLIT, protocol, seed=seed, device=cfg.torch_device, num_people=people)
        scored = result.accuracy[:, protocol.warmup_episodes:]
        rows.append({"env": preset.name, "ot_lr": lr, "accuracy": float(scored.mean()), "people": people,
                     "episodes": protocol.episodes, "chosen": False})
    best = choose_on_eval(rows, lambda r: r["ot_lr"])
    best["chosen"] = True
    return best["ot_lr"], rows


def choose_on_eval(candidates, setting):
    """The candidate with the highest eval-split ``accuracy``; ties go to the larger ``setting(candidate)`` (the
    larger learning rate). The one rule behind the ot_lr choice and a sweep summary's best per method."""
    return max(candidates, key=lambda c: (c["accuracy"], setting(c)))


def run_adaptation_study(cfg: AdaptConfig) -> dict[str, list[dict]]:
    """Write adaptation.csv, the switch summary, compute.csv, the lr sweep and the figures into ``cfg.out_dir``."""
    out_dir, device = Path(cfg.out_dir), cfg.torch_device
    rows, compute, sweep, switches = [], [], [], {}
    for preset in cfg.presets:
        make_dataset(cfg, layout.data_dir(out_dir, preset.name), preset)
        checkpoints = pretrain_needed(cfg, preset)
        population = make_population(preset, cfg.seed)
        params = cfg.adapt
        if params.ot_lr is None and needs_psi_lr(params):
            lr, trials = choose_ot_lr(cfg, preset, population, checkpoints)
            sweep += trials
            params = dataclasses.replace(params, ot_lr=lr)

        def agent_for(method, batch_size, seed, device, params=params):
            return make_agent(
                method, preset, batch_size, params=params, checkpoints=checkpoints, model_config=cfg.model, seed=seed,
                device=device,
            )

        jobs = [(m, s, st) for m in params.methods for s in params.splits for st in cfg.settings]
        for method, split, setting in progress_bar(cfg.progress, iterable=jobs, desc=f"adapt {preset.name}"):
            people = min(params.num_people, len(population[split]))
            protocol = params.protocol(setting)
            results = []
            for k in range(params.seeds):
                run_seed = derive_seed(cfg.seed, "protocol", k)
                agent = agent_for(method, people, derive_seed(run_seed, "agent", method), device)
                results.append(run_protocol(agent, population, split, protocol, seed=run_seed, device=device, num_people=people))
            rows += adaptation_rows(preset.name, split, setting, method, results, protocol.labels)
            if setting == "nonstationary":
                switches[(preset.name, split)] = (
                    params.switch, sum(r.same_mode_share for r in results) / len(results)
                )
        for method in params.methods:
            compute.append(compute_row(
                method, population, lambda b, m=method: agent_for(m, b, cfg.seed, "cpu"), cfg.seed,
                params.protocol("stationary"),
            ))
    params = cfg.adapt
    summary = switch_summary(rows, params.switch_episode, switches) if "nonstationary" in cfg.settings else []
    write_csv(out_dir / "adaptation.csv", rows, ADAPTATION_COLUMNS)
    write_csv(out_dir / "adaptation_switch.csv", summary, SUMMARY_COLUMNS)
    write_csv(out_dir / "compute.csv", compute, COMPUTE_COLUMNS)
    write_csv(out_dir / "ot_lr_sweep.csv", sweep, SWEEP_COLUMNS)
    figures = adaptation_figures(rows, cfg.settings, out_dir, params.switch_episode)
    loggers = Loggers(cfg.logger, out_dir, f"adapt-{'-'.join(p.name for p in cfg.presets)}-seed{cfg.seed}")
    loggers.log_table("adapt/accuracy", ADAPTATION_COLUMNS, [[r[c] for c in ADAPTATION_COLUMNS] for r in rows])
    loggers.log_table("adapt/compute", COMPUTE_COLUMNS, [[r[c] for c in COMPUTE_COLUMNS] for r in compute])
    for name, path in figures.items():
        loggers.log_image(f"adapt/{name}", path)
    loggers.close()
    return {"adaptation": rows, "switch": summary, "compute": compute, "sweep": sweep}
