"""What the sections share: the machine's description, peak RSS, the JSON writer, latency under the benchmark's
key names, and running a recipe (or any command) in a fresh process while measuring it."""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from .. import jsonio
from ..seeding import generator
from ..timing import latency_us

#: the recipes' folder of this checkout (the sections that time a recipe run it from here)
RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def write_json(results: dict, path: str | Path) -> Path:
    """Write ``results`` to ``path`` atomically (a temp file renamed over it)."""
    return jsonio.write_json(path, results, indent=2)


def machine() -> dict:
    """What the figures were measured on, with :func:`yardstick`: this machine's speed now."""
    return {
        "cpus": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "python": sys.version.split()[0],
        "yardstick": yardstick(),
    }


#: the yardstick's matmul: one pretraining step's widest product (batch 128 x history 50 tokens, d 32 -> MLP 128)
YARDSTICK_MM = (6400, 32, 128)


def yardstick(repeats: int = 5) -> dict:
    """Two fixed workloads timed now, the best of ``repeats`` (the least disturbed): the interpreter
    (``python_loop_s``, 10^6 iterations of a Python loop, what a tiny model's step overhead runs on) and one core's
    fp32 matmul throughput (``matmul_gflops_1thread``, :data:`YARDSTICK_MM`, what the pretraining and the Online
    Transformer's fine-tuning are bound by), with the 1-minute load average. This machine's speed drifts between
    days and within seconds (docs/speed-history.md); a figure taken beside its yardstick can be set beside one
    taken on another day."""
    def loop() -> float:
        start, total = time.perf_counter(), 0
        for i in range(1_000_000):
            total += i & 7
        return time.perf_counter() - start

    m, k, n = YARDSTICK_MM
    a, b = torch.rand(m, k, generator=generator(0, "yardstick", "a")), torch.rand(k, n, generator=generator(0, "yardstick", "b"))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        def matmul() -> float:
            start = time.perf_counter()
            for _ in range(50):
                torch.mm(a, b)
            return 50 * 2 * m * k * n / (time.perf_counter() - start) / 1e9

        matmul()  # warm-up
        gflops = max(matmul() for _ in range(repeats))
    finally:
        torch.set_num_threads(threads)
    return {"python_loop_s": min(loop() for _ in range(repeats)), "matmul_gflops_1thread": gflops,
            "loadavg_1min": os.getloadavg()[0]}


def latency(fn, warmup: int, repeats: int, no_grad: bool = False) -> dict:
    """:func:`blrhac_rl.timing.latency_us` under the benchmark's key names."""
    lat = latency_us(fn, warmup=warmup, repeats=repeats, no_grad=no_grad)
    return {"median_us": lat["median"], "p99_us": lat["p99"]}


def recipe_command(name: str, *args: str) -> list[str]:
    """``python recipes/<name>.py <args>`` with this interpreter."""
    return [sys.executable, str(RECIPES / f"{name}.py"), *args]


def timed_run(cmd: list[str], env: dict | None = None) -> float:
    """Wall seconds of ``cmd`` in a fresh process (its output captured); a failure raises with its stderr."""
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd[1:4])} ... failed (exit {proc.returncode}):\n{proc.stderr[-4000:]}")
    return wall


def measured(cmd: list[str], threads: int, cwd: Path | None = None) -> dict:
    """Run ``cmd`` in a fresh process with ``threads`` threads: its exit status, wall time and peak RSS (of the
    largest process it started, e.g. a torchrun worker)."""
    code = (
        "import json, resource, subprocess, sys, time\n"
        "t = time.perf_counter()\n"
        "r = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
        "sys.stderr.write(r.stderr[-4000:] if r.returncode else '')\n"
        "print(json.dumps({'rc': r.returncode, 'wall_s': time.perf_counter() - t, 'stdout': r.stdout[-2000:],\n"
        "                  'peak_rss_mib': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))\n"
    )
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "WANDB_MODE": "offline"}
    proc = subprocess.run([sys.executable, "-c", code, *cmd], capture_output=True, text=True, env=env, cwd=cwd)
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if result["rc"]:
        raise RuntimeError(f"{' '.join(cmd[:4])} ... failed:\n{proc.stderr}")
    return result


def logged_rate(out_dir: Path) -> float:
    """Median ``time/samples_per_s`` over the run's logged steps after the first (which pays the warm-up)."""
    (csv,) = out_dir.glob("*/scalars/time/samples_per_s.csv")
    values = [float(line.split(",")[1]) for line in csv.read_text().split()[1:]]
    return statistics.median(values)
