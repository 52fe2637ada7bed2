"""Training throughput of the recipe's own step against a bare PyTorch loop, per backbone, and batch-1 decision
latency.

For each backbone (head prior) the real ``recipes/pretrain.py`` runs in a fresh process (env small, scale quick,
the recipe's default batch ``optim.batch_size``, eval cadence ``train.eval_interval`` and intra-op thread count,
``train.max_steps`` fixed, no early stop, no scoring); its samples/s is ``steps * batch / train_seconds`` from
its own ``metrics.json``. Beside it, :func:`~blrhac_rl.benchmarks.bare.repeat_run` repeats that run as a bare
loop (same model, initialisation, optimiser, batches, steps and evaluations) in a fresh process with the same
thread count (``threads`` of the run's ``metrics.json``; without it, a fresh process's default).

One pair of short fresh processes varies by ±0.15 in its ratio on this machine, more than the 15% it is judged
by, so each backbone runs ``repeats`` pairs, recipe then bare, one after the other; its figures are the medians
of each side (both sides treated alike), and every pair's ratio is kept beside them.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from ..checkpoint import load_model
from ..data import generate_dataset, load_dataset
from ..modules.backbones import BACKBONES
from ..modules.model import ModelConfig
from ..presets import load_preset
from .common import latency, logged_rate, recipe_command, timed_run

HEAD = "prior"
#: the recipe's samples/s at least this share of the bare loop's on every backbone (within 15%)
TARGET_RATIO = 0.87
#: where the recipe's csv logger writes its logged samples/s (what :func:`~.common.logged_rate` reads)
LOGGED_RATE = "*/scalars/time/samples_per_s.csv"


def recipe_run(preset: str, backbone: str, steps: int, seed: int, data: Path, out_dir: Path) -> dict:
    """``recipes/pretrain.py`` for ``steps`` steps in a fresh process: its samples/s from its ``metrics.json``
    (``steps * optim.batch_size / train_seconds``, evaluations included), the median of its logged
    ``time/samples_per_s`` (None below two logs), its batch, eval cadence and thread count (None when it does not record one)."""
    timed_run(recipe_command(
        "pretrain", f"env={preset}", "scale=quick", f"seed={seed}", f"model.backbone={backbone}", f"model.head={HEAD}",
        f"train.max_steps={steps}", "train.patience=1000000", "score=false", "logger.backends=[csv]",
        "progress=false", "device=cpu", f"data_dir={data}", f"out_dir={out_dir}",
    ))
    metrics = json.loads((out_dir / "metrics.json").read_text())
    record = json.loads((out_dir / "config.json").read_text())
    batch = record["optim"]["batch_size"]
    return {
        "samples_per_s": metrics["steps"] * batch / metrics["train_seconds"],
        "logged_samples_per_s": _logged(out_dir),
        "steps": metrics["steps"],
        "batch_size": batch,
        "eval_interval": record["train"]["eval_interval"],
        "threads": metrics.get("threads"),
    }


def _logged(out_dir: Path) -> float | None:
    """:func:`~.common.logged_rate` of the run, None when it logged fewer than two rates (it skips the first)."""
    files = list(out_dir.glob(LOGGED_RATE))
    return logged_rate(out_dir) if files and len(files[0].read_text().split()) >= 2 else None


def bare_run(data: Path, run_dir: Path, threads: int | None) -> dict:
    """:func:`~blrhac_rl.benchmarks.bare.repeat_run` of ``run_dir`` in a fresh process with ``threads`` threads."""
    proc = subprocess.run(
        [sys.executable, "-m", "blrhac_rl.benchmarks.bare", str(data), str(run_dir), str(threads or "default")],
        capture_output=True, text=True,
    )
    if proc.returncode:
        raise RuntimeError(f"the bare loop of {run_dir.name} failed (exit {proc.returncode}):\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def training_benchmark(
    preset: str = "small", backbones=tuple(BACKBONES.names()), steps: int = 100, seed: int = 0, repeats: int = 3
) -> dict:
    """Per backbone: the recipe's samples/s, the bare loop's (medians over ``repeats`` pairs), their ratio and
    whether it meets :data:`TARGET_RATIO`, each pair's ratio, and the batch-1 decision latency of the run's best
    checkpoint (this process's threads)."""
    spec = load_preset(preset)
    out: dict = {"preset": preset, "steps": steps, "repeats": repeats, "target_ratio": TARGET_RATIO, "backbones": {}}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        split = load_dataset(generate_dataset(preset, "quick", seed, data, progress=False))["train"]
        for backbone in backbones:
            pairs, run_dirs = [], [Path(tmp) / f"{backbone}-{r}" for r in range(repeats)]
            for run_dir in run_dirs:
                ours = recipe_run(preset, backbone, steps, seed, data, run_dir)
                pairs.append((ours, bare_run(data, run_dir, ours["threads"])))
            recipe = statistics.median(o["samples_per_s"] for o, _ in pairs)
            bare = statistics.median(b["samples_per_s"] for _, b in pairs)
            logged = [o["logged_samples_per_s"] for o, _ in pairs if o["logged_samples_per_s"] is not None]
            ours, bare_last = pairs[-1]  # batch, cadence and threads are the same in every pair
            cfg = ModelConfig(backbone=backbone, head=HEAD)
            model = load_model(run_dirs[-1] / "best.pt", spec, cfg)
            window = split.windows(torch.tensor([len(split) // 2]), cfg.history, cross_episode=True)
            ratio = recipe / bare
            out["backbones"][backbone] = {
                "recipe_samples_per_s": recipe,
                "recipe_logged_samples_per_s": statistics.median(logged) if logged else None,
                "bare_samples_per_s": bare,
                "pair_ratios": [o["samples_per_s"] / b["samples_per_s"] for o, b in pairs],
                "ratio": ratio,
                "met": ratio >= TARGET_RATIO,
                "threads": bare_last["threads"],
                "recipe_recorded_threads": ours["threads"] is not None,
                "decision_latency": latency(lambda: model(window.clone()), warmup=10, repeats=200, no_grad=True),
            }
            out.update(batch_size=ours["batch_size"], eval_interval=ours["eval_interval"])
    out["met"] = all(row["met"] for row in out["backbones"].values())
    return out


def run(cfg) -> dict:
    return training_benchmark(backbones=cfg.training_backbones, steps=cfg.training_steps, repeats=cfg.training_repeats)


def format(result: dict) -> str:
    lines = [
        f"training ({result['preset']}, quick config; the recipe's step: {result['steps']} steps of batch "
        f"{result['batch_size']}, eval every {result['eval_interval']} steps; medians of {result.get('repeats', 1)} "
        "recipe/bare pairs)",
        "  backbone          recipe samples/s   bare loop   recipe/bare  threads   decision p50/p99 (us)   each pair",
    ]
    for name, row in result["backbones"].items():
        lat = row["decision_latency"]
        threads = f"{row['threads']}" + ("" if row["recipe_recorded_threads"] else "*")
        lines.append(
            f"  {name:<16} {row['recipe_samples_per_s']:>17,.0f} {row['bare_samples_per_s']:>11,.0f} "
            f"{row['ratio']:>12.2f} {threads:>8} {lat['median_us']:>13,.0f} / {lat['p99_us']:,.0f}"
            + ("   " + " ".join(f"{x:.2f}" for x in row["pair_ratios"]) if row.get("pair_ratios") else "")
        )
    if not all(row["recipe_recorded_threads"] for row in result["backbones"].values()):
        lines.append("  * the run's metrics.json records no thread count: the bare loop ran at a fresh process's default")
    lines.append(f"  -> target recipe >= {result['target_ratio']:.2f}x the bare loop on every backbone: met {result['met']}")
    return "\n".join(lines)
