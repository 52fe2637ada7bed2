"""The zero-shot study behind Table 1: every backbone x head per env, trained or reused, plus reference rows."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Sequence

from ..logging import LoggerConfig, Loggers
from ..modules.model import ModelConfig
from ..population import make_population
from ..checkpoint import model_signature
from ..pretraining import OptimConfig, TrainConfig, ensure_dataset, pretrain
from ..presets import load_preset
from ..report.table1 import claims_markdown, table1_claims, table1_markdown
from ..report.tables import write_csv, write_text
from .zero_shot import REGIMES, TABLE_COLUMNS, evaluate_policy, fixed_theta_policy, random_reference, summary_row

BACKBONES = ("shallow_linear", "deep_linear", "mlp", "transformer")
HEADS = ("no_prior", "prior")


def env_dir(out_dir: Path, env: str) -> Path:
    return Path(out_dir) / env


def train_or_reuse(
    env: str,
    model_cfg: ModelConfig,
    root: Path,
    seed: int,
    scale: str,
    optim: OptimConfig,
    train: TrainConfig,
    logger: LoggerConfig,
    device,
    progress: bool,
) -> dict[str, Any]:
    """metrics.json of ``root/models/<backbone>-<head>``: reused when it matches, resumed when interrupted."""
    preset = load_preset(env)
    run_dir = root / "models" / f"{model_cfg.backbone}-{model_cfg.head}"
    metrics = run_dir / "metrics.json"
    if metrics.is_file():
        stored = json.loads(metrics.read_text())
        if stored.get("signature") == model_signature(preset, model_cfg):
            return stored
        raise FileExistsError(f"{metrics} belongs to another model config; choose another out_dir")
    return pretrain(
        preset, model_cfg, root / "data", run_dir, seed=seed, scale=scale, optim=optim, train=train,
        logger=logger, device=device, resume=(run_dir / "last.pt").exists(), progress=progress,
    )


def reference_rows(env: str, root: Path, seed: int, scale: str, history: int) -> list[dict]:
    """``random`` and ``population_mean`` rows for both test splits and both regimes."""
    preset = load_preset(env)
    dataset = ensure_dataset(root / "data", preset, scale, seed, progress=False)
    mean_theta = make_population(preset, seed).mean_theta
    rows = []
    for split in ("test", "test_far"):
        for regime in REGIMES:
            rows.append(summary_row(env, "random", "-", split, regime, random_reference(dataset[split], regime)))
            per_person = evaluate_policy(fixed_theta_policy(mean_theta), dataset[split], regime, history, seed=seed)
            rows.append(summary_row(env, "population_mean", "-", split, regime, per_person))
    return rows


def run_zero_shot_study(
    envs: Sequence[str],
    out_dir: str | Path,
    model_cfg: ModelConfig,
    seed: int = 0,
    scale: str = "quick",
    backbones: Sequence[str] = BACKBONES,
    heads: Sequence[str] = HEADS,
    optim: OptimConfig | None = None,
    train: TrainConfig | None = None,
    logger: LoggerConfig | None = None,
    device="cpu",
    progress: bool = True,
) -> list[dict]:
    """Train (or reuse) every backbone x head per env; write zero_shot.csv and zero_shot.md into ``out_dir``."""
    out_dir = Path(out_dir)
    optim, train, logger = optim or OptimConfig(), train or TrainConfig(), logger or LoggerConfig()
    presets = [load_preset(env) for env in envs]
    rows = []
    for preset in presets:
        root = env_dir(out_dir, preset.name)
        ensure_dataset(root / "data", preset, scale, seed, progress)
        for backbone in backbones:
            for head in heads:
                cfg = dataclasses.replace(model_cfg, backbone=backbone, head=head)
                rows += train_or_reuse(preset.name, cfg, root, seed, scale, optim, train, logger, device, progress)["zero_shot"]
        rows += reference_rows(preset.name, root, seed, scale, model_cfg.history)
    write_csv(out_dir / "zero_shot.csv", rows, TABLE_COLUMNS)
    write_text(out_dir / "zero_shot.md", zero_shot_markdown(rows))
    loggers = Loggers(logger, out_dir, f"zero-shot-{'-'.join(envs)}-seed{seed}")
    loggers.log_table("zero_shot/table", TABLE_COLUMNS, [[r[c] for c in TABLE_COLUMNS] for r in rows])
    loggers.close()
    return rows


def zero_shot_markdown(rows: Sequence[dict]) -> str:
    parts = ["# Zero-shot coordination (Table 1)", ""]
    for split, regime, title in [
        ("test", "zero_shot", "Test people, first episode (zero-shot)"),
        ("test_far", "zero_shot", "Far-mode people, first episode (zero-shot)"),
        ("test", "with_history", "Test people, last episode with history across episodes"),
    ]:
        parts += [f"## {title}", "", "Accuracy [95% CI over people].", "", table1_markdown(rows, split, regime), ""]
    parts += ["## The paper's claims, checked on the test split (zero-shot)", "", claims_markdown(table1_claims(rows)), ""]
    return "\n".join(parts)
