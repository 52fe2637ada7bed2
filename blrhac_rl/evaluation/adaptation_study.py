"""The adaptation study behind Figs 3-4: Linear vs BLR-HAC vs Online Transformer per env, both settings,
plus the compute accounting of each method (``compute.csv``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import torch

from ..agents.factory import make_agent
from ..logging import LoggerConfig, Loggers
from ..modules.model import ModelConfig
from ..population import make_population
from ..pretraining import OptimConfig, TrainConfig, ensure_dataset
from ..presets import load_preset
from ..progress import progress_bar
from ..report.figures import adaptation_figure
from ..report.tables import write_csv
from ..seeding import derive_seed
from .accounting import COMPUTE_COLUMNS, compute_row
from .adaptation import ADAPTATION_COLUMNS, SETTINGS, SUMMARY_COLUMNS, adaptation_rows, check_protocol, run_protocol, switch_summary
from .table1 import env_dir, train_or_reuse

#: Pretrained models each method needs: (backbone, head).
NEEDS = {
    "linear": [],
    "linear_population": [("shallow_linear", "prior")],
    "blrhac": [("transformer", "prior")],
    "blrhac_once": [("transformer", "prior")],
    "online_transformer": [("transformer", "prior")],
}


@dataclass
class AdaptParams:
    """Methods and protocol of the adaptation study (paper: lr in {1, 5, 10} for linear models, the largest
    kept; 1e-2..1e-5 for the Online Transformer, the largest kept; 5 SGD steps between episodes)."""

    methods: list[str] = field(default_factory=lambda: ["linear", "blrhac", "online_transformer"])  #: any of NEEDS
    update: str = "perceptron"  #: online rule of Linear and BLR-HAC: perceptron or logistic
    lr: float = 10.0  #: online learning rate alpha of Linear and BLR-HAC
    schedule: str = "every_step"  #: BLR-HAC bootstrap schedule for method "blrhac": every_step or once
    ot_lr: float = 1e-2  #: Online Transformer SGD learning rate
    sgd_steps: int = 5  #: Online Transformer SGD steps between episodes
    ot_batch: int = 16  #: Online Transformer decisions per SGD step (0 = all collected, as the paper; 16 keeps CPU runs short)
    episodes: int = 20  #: episodes with each person
    switch_episode: int = 10  #: nonstationary: the last episode before the switch
    seeds: int = 1  #: protocol seeds (seed, seed+1, ...); >= 3 adds CIs over seeds
    num_people: int = 100  #: test people per split (at most the split's size)
    splits: list[str] = field(default_factory=lambda: ["test", "test_far"])  #: splits to run


def expand_settings(setting: str) -> list[str]:
    if setting == "both":
        return list(SETTINGS)
    if setting not in SETTINGS:
        raise ValueError(f"setting: expected stationary, nonstationary or both, got {setting!r}")
    return [setting]


def check_params(params: AdaptParams) -> None:
    unknown = [m for m in params.methods if m not in NEEDS]
    if unknown:
        raise ValueError(f"adapt.methods: unknown {unknown}; expected some of {sorted(NEEDS)}")
    for name in ("lr", "ot_lr"):
        value = getattr(params, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"adapt.{name}: expected a learning rate > 0, got {value!r}")
    check_protocol("nonstationary", params.episodes, params.switch_episode)
    for name in ("seeds", "num_people", "sgd_steps"):
        value = getattr(params, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"adapt.{name}: expected a positive integer, got {value!r}")
    if isinstance(params.ot_batch, bool) or not isinstance(params.ot_batch, int) or params.ot_batch < 0:
        raise ValueError(f"adapt.ot_batch: expected an integer >= 0, got {params.ot_batch!r}")


def _agent_kwargs(method: str, params: AdaptParams, checkpoints: dict) -> dict:
    if method == "linear":
        return dict(name="linear", init="zeros", update=params.update, lr=params.lr)
    if method == "linear_population":
        return dict(name="linear", init="population", update=params.update, lr=params.lr, checkpoints=checkpoints)
    if method in ("blrhac", "blrhac_once"):
        schedule = "once" if method == "blrhac_once" else params.schedule
        return dict(name="blrhac", update=params.update, lr=params.lr, schedule=schedule, checkpoints=checkpoints)
    return dict(
        name="online_transformer", lr=params.ot_lr, sgd_steps=params.sgd_steps, batch_windows=params.ot_batch,
        checkpoints=checkpoints,
    )


def run_adaptation_study(
    envs: Sequence[str],
    out_dir: str | Path,
    settings: Sequence[str],
    params: AdaptParams,
    model_cfg: ModelConfig,
    seed: int = 0,
    scale: str = "quick",
    optim: OptimConfig | None = None,
    train: TrainConfig | None = None,
    logger: LoggerConfig | None = None,
    device="cpu",
    progress: bool = True,
) -> dict[str, list[dict]]:
    """Run every method x split x setting x seed per env; write adaptation.csv, the switch summary,
    compute.csv and the two figures into ``out_dir``."""
    check_params(params)
    presets = [load_preset(env) for env in envs]
    out_dir = Path(out_dir)
    optim, train, logger = optim or OptimConfig(), train or TrainConfig(), logger or LoggerConfig()
    rows, compute = [], []
    for preset in presets:
        root = env_dir(out_dir, preset.name)
        ensure_dataset(root / "data", preset, scale, seed, progress)
        checkpoints = {}
        for backbone, head in sorted({need for m in params.methods for need in NEEDS[m]}):
            cfg = dataclasses.replace(model_cfg, backbone=backbone, head=head)
            train_or_reuse(preset.name, cfg, root, seed, scale, optim, train, logger, device, progress)
            checkpoints[f"{backbone}-{head}"] = root / "models" / f"{backbone}-{head}" / "best.pt"
        population = make_population(preset, seed)
        jobs = [(m, s, st) for m in params.methods for s in params.splits for st in settings]
        for method, split, setting in progress_bar(progress, iterable=jobs, desc=f"adapt {preset.name}"):
            people = min(params.num_people, len(population[split]))
            per_seed = []
            for k in range(params.seeds):
                run_seed = seed + k
                agent = make_agent(
                    preset=preset, batch_size=people, seed=derive_seed(run_seed, "agent", method), device=device,
                    **_agent_kwargs(method, params, checkpoints),
                )
                per_seed.append(run_protocol(
                    agent, population, split, setting, params.episodes, params.switch_episode,
                    seed=run_seed, device=device, num_people=people,
                ))
            rows += adaptation_rows(preset.name, split, setting, method, torch.stack(per_seed))
        for method in params.methods:
            compute.append(compute_row(preset, method, population, lambda batch, m=method: make_agent(
                preset=preset, batch_size=batch, seed=seed, device="cpu", **_agent_kwargs(m, params, checkpoints)
            ), params.update))
    summary = switch_summary(rows, params.switch_episode) if "nonstationary" in settings else []
    write_csv(out_dir / "adaptation.csv", rows, ADAPTATION_COLUMNS)
    write_csv(out_dir / "adaptation_switch.csv", summary, SUMMARY_COLUMNS)
    write_csv(out_dir / "compute.csv", compute, COMPUTE_COLUMNS)
    figures = {}
    for setting in settings:
        figures[setting] = adaptation_figure(
            rows, setting, out_dir / f"adaptation_{setting}.png", params.switch_episode
        )
    loggers = Loggers(logger, out_dir, f"adapt-{'-'.join(envs)}-seed{seed}")
    loggers.log_table("adapt/accuracy", ADAPTATION_COLUMNS, [[r[c] for c in ADAPTATION_COLUMNS] for r in rows])
    loggers.log_table("adapt/compute", COMPUTE_COLUMNS, [[r[c] for c in COMPUTE_COLUMNS] for r in compute])
    for setting, path in figures.items():
        loggers.log_image(f"adapt/{setting}", path)
    loggers.close()
    return {"adaptation": rows, "switch": summary, "compute": compute}
