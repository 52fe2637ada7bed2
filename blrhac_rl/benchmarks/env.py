"""Environment throughput: the batched TorchRL env vs the Gymnasium env a user would loop over, per preset, and
the paper-scale ``large`` dataset generated to disk in a fresh process."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium
import numpy as np

from .. import keys
from ..envs.runner import run_episode
from ..envs.torchrl_env import ExpertPolicy, SurfaceRearrangementEnv
from ..presets import load_preset
from .common import peak_rss_mib

PRESETS = ("small", "medium", "large")


def torchrl_steps_per_second(preset: str, batch_size: int = 8192, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of batched generation: the expert acting through the TorchRL env, reset + N steps."""
    env = SurfaceRearrangementEnv(preset, batch_size=batch_size, seed=seed, persist_preference=False)
    expert = ExpertPolicy(env)
    n = env.preset.horizon
    steps, start = 0, time.perf_counter()
    while True:
        run_episode(env, expert)
        steps += batch_size * n
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return steps / elapsed


def gym_steps_per_second(preset: str, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of the Gymnasium env in the plain Python loop a user would write (legal random actions)."""
    env = gymnasium.make("blrhac_rl/SurfaceRearrangement-v0", preset=preset)
    rng = np.random.default_rng(seed)
    steps, start = 0, time.perf_counter()
    obs, _ = env.reset(seed=seed)
    while True:
        for _ in range(1000):
            action = int(rng.choice(np.flatnonzero(obs[keys.ACTION_MASK])))
            obs, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                obs, _ = env.reset()
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return steps / elapsed


def paper_generation(preset: str = "large", seed: int = 0) -> dict:
    """Wall time and peak RSS of generating the paper-scale dataset of ``preset`` in a fresh process."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"
        code = (
            "import resource, sys, time, json\n"
            "from blrhac_rl.data import generate_dataset\n"
            "t = time.perf_counter()\n"
            f"generate_dataset({preset!r}, 'paper', {seed}, {str(out)!r}, progress=False)\n"
            "wall = time.perf_counter() - t\n"
            "print(json.dumps({'wall_s': wall, 'peak_rss_mib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))\n"
        )
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        result["transitions"] = sum(
            c["transitions"] for c in json.loads((out / "manifest.json").read_text())["counts"].values()
        )
        result["disk_mib"] = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
        return result


def env_benchmark(presets=PRESETS, batch_size: int = 8192, seconds: float = 2.0) -> dict:
    """TorchRL vs Gymnasium env throughput per preset, and their ratio."""
    rows = {}
    for name in presets:
        load_preset(name)
        torchrl_rate = torchrl_steps_per_second(name, batch_size, seconds)
        gym_rate = gym_steps_per_second(name, seconds)
        rows[name] = {
            "torchrl_steps_per_s": torchrl_rate,
            "gym_steps_per_s": gym_rate,
            "ratio": torchrl_rate / gym_rate,
            "batch_size": batch_size,
            "peak_rss_mib": peak_rss_mib(),
        }
    return rows


def run(cfg) -> dict:
    """``presets``: the throughput rows; ``paper_generation_large`` unless ``skip_paper``."""
    result = {"presets": env_benchmark(batch_size=cfg.batch_size, seconds=cfg.seconds)}
    if not cfg.skip_paper:
        result["paper_generation_large"] = paper_generation("large")
    return result


def format(result: dict) -> str:
    lines = ["env steps/s       torchrl       gym   ratio  peak RSS MiB"]
    for name, row in result["presets"].items():
        lines.append(
            f"  {name:<8} {row['torchrl_steps_per_s']:>12,.0f} {row['gym_steps_per_s']:>9,.0f} "
            f"{row['ratio']:>7.0f}x {row['peak_rss_mib']:>8.0f}"
        )
    paper = result.get("paper_generation_large")
    if paper is not None:
        lines.append(
            f"paper-scale large to disk: {paper['transitions']:,} transitions in {paper['wall_s']:.1f} s "
            f"({paper['transitions'] / paper['wall_s']:,.0f} steps/s), peak RSS {paper['peak_rss_mib']:.0f} MiB, "
            f"{paper['disk_mib']:.0f} MiB on disk"
        )
    return "\n".join(lines)
