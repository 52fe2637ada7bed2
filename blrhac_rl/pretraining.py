"""Behaviour-cloning pretraining of psi (paper Alg. 3) with evaluation, early stopping and exact resume.

Randomness is counter-based: the batch and the dropout masks of step ``t`` come from generators seeded by
(seed, t). A run resumed from its ``last`` checkpoint therefore replays exactly what the uninterrupted run
would have done, and the loop stays a plain single-process loop that DDP could wrap.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from . import keys
from .checkpoint import load_checkpoint, load_model, model_signature, save_checkpoint
from .data import generate_dataset, load_dataset
from .data.dataset import Dataset, SplitData
from .evaluation.zero_shot import REGIMES, evaluate_policy, summary_row
from .logging import LoggerConfig, Loggers
from .modules.model import ModelConfig, make_model
from .objectives import make_bc_loss
from .presets import Preset, load_preset
from .progress import progress_bar
from .seeding import derive_seed


@dataclass
class OptimConfig:
    """AdamW settings (the authors: batch 640, weight decay 1e-4)."""

    lr: float = 1e-3  #: AdamW learning rate
    weight_decay: float = 1e-4  #: AdamW weight decay
    batch_size: int = 128  #: history windows per step (authors: 640)
    grad_clip: float = 1.0  #: max gradient norm (0 = no clipping)


#: The authors' optimiser settings: AdamW, batch 640, weight decay 1e-4 (their learning rate was swept in
#: 1e-3..1e-6 per model and env and is not reported, so the default 1e-3 stays).
AUTHORS_OPTIM = OptimConfig(batch_size=640, weight_decay=1e-4)


@dataclass
class TrainConfig:
    """How long to train and when to evaluate."""

    max_steps: int = 600  #: optimiser steps at most (quick CPU default; paper runs use far more)
    eval_interval: int = 50  #: steps between evaluations on the eval split (and `last` checkpoints)
    eval_windows: int = 1024  #: eval-split decisions scored at every evaluation (a fixed random subset)
    patience: int = 10  #: evaluations without improvement before early stopping
    interrupt_after: int = 0  #: stop as if interrupted after this many steps (0 = never); resume=true continues


def ensure_dataset(data_dir: str | Path, preset: Preset, scale: str, seed: int, progress: bool = True) -> Dataset:
    """Open the dataset in ``data_dir``, generating it first when the directory does not exist."""
    data_dir = Path(data_dir)
    if not data_dir.exists():
        generate_dataset(preset, scale, seed, data_dir, progress=progress)
    return load_dataset(data_dir, preset=preset)


def sample_batch(split: SplitData, batch_size: int, history: int, seed: int, step: int):
    """The training windows of step ``step``: uniform over the split's transitions, across episodes."""
    generator = torch.Generator().manual_seed(derive_seed(seed, "batch", step))
    index = torch.randint(len(split), (batch_size,), generator=generator)
    return split.windows(index, history, cross_episode=True)


@torch.no_grad()
def evaluate_accuracy(model, split: SplitData, index: torch.Tensor, history: int, device, batch_size: int = 1024) -> float:
    """Accuracy of the greedy (argmax) decision on fixed eval windows; the model is put in eval mode."""
    was_training = model.training
    model.eval()
    correct = 0
    for start in range(0, len(index), batch_size):
        batch = split.windows(index[start : start + batch_size], history, cross_episode=True).to(device)
        logits = model(batch)[keys.LOGITS]
        correct += int((logits.argmax(-1) == batch[keys.CORRECTION]).sum())
    model.train(was_training)
    return correct / len(index)


def build_model(preset: Preset, model_cfg: ModelConfig, device: torch.device, seed: int):
    torch.manual_seed(derive_seed(seed, "init", model_cfg.backbone, model_cfg.head))
    return make_model(preset, model_cfg).to(device)


def pretrain(
    preset: str | Preset,
    model_cfg: ModelConfig,
    data_dir: str | Path,
    out_dir: str | Path,
    seed: int = 0,
    scale: str = "quick",
    loss: str = "bc",
    optim: OptimConfig | None = None,
    train: TrainConfig | None = None,
    logger: LoggerConfig | None = None,
    device: str | torch.device = "cpu",
    resume: bool = False,
    progress: bool = True,
    config: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train psi by behaviour cloning; writes ``best.pt``, ``last.pt`` and ``metrics.json`` into ``out_dir``."""
    preset = load_preset(preset)
    optim, train, logger = optim or OptimConfig(), train or TrainConfig(), logger or LoggerConfig()
    _validate(optim, train)
    out_dir = Path(out_dir)
    device = torch.device(device)
    signature = model_signature(preset, model_cfg)
    metrics_path, last_path, best_path = out_dir / "metrics.json", out_dir / "last.pt", out_dir / "best.pt"
    if out_dir.exists() and not resume and any(out_dir.glob("*.pt")):
        raise FileExistsError(
            f"out_dir {out_dir} already holds checkpoints; pass resume=true to continue it or choose another out_dir"
        )
    dataset = ensure_dataset(data_dir, preset, scale, seed, progress)
    for split in ("train", "eval"):
        dataset[split]
    train_split, eval_split = dataset["train"], dataset["eval"]
    k = model_cfg.history

    model = build_model(preset, model_cfg, device, seed)
    loss_module = make_bc_loss(loss, model)
    optimizer = torch.optim.AdamW(model.parameters(), lr=optim.lr, weight_decay=optim.weight_decay)
    eval_gen = torch.Generator().manual_seed(derive_seed(seed, "eval_windows"))
    eval_index = torch.randperm(len(eval_split), generator=eval_gen)[: train.eval_windows]

    step, best, since_best, elapsed = 0, -1.0, 0, 0.0
    if resume and last_path.exists():
        state = load_checkpoint(last_path, expected_signature=signature)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step, best, since_best = state["step"], state["best"], state["extra"]["since_best"]
        elapsed = state["extra"]["elapsed"]
    stopped_early, interrupted = since_best >= train.patience, False
    out_dir.mkdir(parents=True, exist_ok=True)
    run_name = f"pretrain-{preset.name}-{model_cfg.backbone}-{model_cfg.head}-seed{seed}"
    loggers = Loggers(logger, out_dir, run_name, config=config)

    model.train()
    bar = progress_bar(progress, total=train.max_steps, initial=step, desc=run_name, unit="step")
    start = time.perf_counter() - elapsed
    while step < train.max_steps and not stopped_early:
        batch = sample_batch(train_split, optim.batch_size, k, seed, step).to(device)
        torch.manual_seed(derive_seed(seed, "dropout", step))
        out = loss_module(batch)
        optimizer.zero_grad(set_to_none=True)
        out["loss_bc"].backward()
        if optim.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), optim.grad_clip)
        optimizer.step()
        step += 1
        bar.update(1)
        if step % 10 == 0:
            loggers.log_metrics(
                {"train/loss": out["loss_bc"].item(), "train/accuracy": out["accuracy"].item()}, step
            )
        if step % train.eval_interval == 0 or step == train.max_steps:
            accuracy = evaluate_accuracy(model, eval_split, eval_index, k, device)
            improved = accuracy > best
            best, since_best = (accuracy, 0) if improved else (best, since_best + 1)
            now = time.perf_counter() - start
            loggers.log_metrics(
                {"eval/accuracy": accuracy, "eval/best_accuracy": best, "time/train_s": now}, step
            )
            bar.set_postfix(eval_acc=f"{accuracy:.3f}", best=f"{best:.3f}")
            if improved:
                save_checkpoint(best_path, {"signature": signature, "model": model.state_dict(), "step": step})
            save_checkpoint(
                last_path,
                {
                    "signature": signature,
                    "model": model.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "step": step,
                    "best": best,
                    "extra": {"since_best": since_best, "elapsed": now},
                },
            )
            if since_best >= train.patience:
                stopped_early = True
                break
        if train.interrupt_after and step >= train.interrupt_after and step < train.max_steps:
            interrupted = True
            break
    bar.close()
    if interrupted:
        loggers.close()
        return {"interrupted_at": step}

    model = load_model(best_path, preset, model_cfg, device)
    rows = []
    for split in ("test", "test_far"):
        for regime in REGIMES:
            per_person = evaluate_policy(lambda b: model(b)[keys.LOGITS], dataset[split], regime, k, device=device)
            rows.append(summary_row(preset.name, model_cfg.backbone, model_cfg.head, split, regime, per_person))
    for row in rows:
        loggers.log_metrics({f"eval/{row['split']}/{row['regime']}/accuracy": row["accuracy"]}, step)
    result = {
        "signature": signature,
        "steps": step,
        "best_eval_accuracy": best,
        "stopped_early": stopped_early,
        "train_seconds": time.perf_counter() - start,
        "zero_shot": rows,
    }
    tmp = metrics_path.with_name(".metrics.json.tmp")
    tmp.write_text(json.dumps(result, indent=2))
    os.replace(tmp, metrics_path)
    loggers.close()
    return result


def _validate(optim: OptimConfig, train: TrainConfig) -> None:
    checks = [
        ("optim.lr", optim.lr, optim.lr > 0),
        ("optim.weight_decay", optim.weight_decay, optim.weight_decay >= 0),
        ("optim.batch_size", optim.batch_size, isinstance(optim.batch_size, int) and optim.batch_size > 0),
        ("optim.grad_clip", optim.grad_clip, optim.grad_clip >= 0),
        ("train.max_steps", train.max_steps, isinstance(train.max_steps, int) and train.max_steps > 0),
        ("train.eval_interval", train.eval_interval, isinstance(train.eval_interval, int) and train.eval_interval > 0),
        ("train.eval_windows", train.eval_windows, isinstance(train.eval_windows, int) and train.eval_windows > 0),
        ("train.patience", train.patience, isinstance(train.patience, int) and train.patience > 0),
        ("train.interrupt_after", train.interrupt_after, isinstance(train.interrupt_after, int) and train.interrupt_after >= 0),
    ]
    for name, value, ok in checks:
        if not ok:
            raise ValueError(f"{name}: invalid value {value!r}")
