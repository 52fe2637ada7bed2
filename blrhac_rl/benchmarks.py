"""Speed and memory figures (the targets live here, not in timed tests); ``recipes/benchmark.py`` prints them.

Every figure is measured in the calling process run, so ratios compare numbers taken on the same machine
at the same time.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from . import keys
from .envs.torchrl_env import ExpertPolicy, SurfaceRearrangementEnv
from .presets import load_preset


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def torchrl_steps_per_second(preset: str, batch_size: int = 8192, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of batched generation: the expert acting through the TorchRL env, reset + N steps."""
    env = SurfaceRearrangementEnv(preset, batch_size=batch_size, seed=seed, persist_preference=False)
    expert = ExpertPolicy(env)
    n = env.preset.horizon
    steps, start = 0, time.perf_counter()
    while True:
        td = env.reset()
        for _ in range(n):
            td = env.step(expert(td)).get("next")
        steps += batch_size * n
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return steps / elapsed


def gym_steps_per_second(preset: str, min_seconds: float = 2.0, seed: int = 0) -> float:
    """Env steps/s of the Gymnasium env in the plain Python loop a user would write (legal random actions)."""
    import gymnasium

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


def env_benchmark(presets=("small", "medium", "large"), batch_size: int = 8192, seconds: float = 2.0) -> dict:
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


def write_json(results: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(results, indent=2))
    os.replace(tmp, path)
    return path


def machine() -> dict:
    return {
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "python": sys.version.split()[0],
    }
