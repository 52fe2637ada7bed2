"""The main job's pretraining stage under load: ``recipes/zero_shot.py env=small scale=quick`` (its dataset made
beforehand, so pretraining and scoring are what is timed) in a fresh process, once on a quiet machine and once
beside ``competitors`` CPU-bound processes (plain Python busy loops)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from ..studies.layout import data_dir
from .common import recipe_command, timed_run

#: the loaded run at most this many times the quiet one's wall time
TARGET_SLOWDOWN = 2.5
#: what each competitor runs: one core kept busy in pure Python
BUSY_LOOP = "while True: pass"


def busy_processes(n: int) -> list[subprocess.Popen]:
    """``n`` fresh Python processes, each spinning one core until killed."""
    procs = []
    try:
        for _ in range(n):
            procs.append(subprocess.Popen([sys.executable, "-c", BUSY_LOOP]))
    except BaseException:
        stop(procs)
        raise
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    """Kill ``procs`` (started by :func:`busy_processes`) and reap them."""
    for proc in procs:
        proc.kill()
    for proc in procs:
        proc.wait()


def load_benchmark(env: str = "small", competitors: int = 2, seed: int = 0, extra: tuple[str, ...] = ()) -> dict:
    """Wall seconds of the zero-shot study on data generated beforehand (``recipes/generate.py`` into the study's
    ``<out_dir>/<env>/data``, copied into the second run's out_dir), quiet and beside ``competitors`` busy
    processes (started before the run, killed after it, whatever happens); ``extra``: more overrides of both runs."""
    with tempfile.TemporaryDirectory() as tmp:
        quiet_dir, loaded_dir = Path(tmp) / "quiet", Path(tmp) / "loaded"
        timed_run(recipe_command("generate", f"env={env}", "scale=quick", f"seed={seed}",
                                 f"out_dir={data_dir(quiet_dir, env)}", "progress=false"))
        shutil.copytree(data_dir(quiet_dir, env), data_dir(loaded_dir, env))
        args = [f"env={env}", "scale=quick", f"seed={seed}", "progress=false", "logger.backends=[csv]", *extra]
        quiet_s = timed_run(recipe_command("zero_shot", *args, f"out_dir={quiet_dir}"))
        procs = busy_processes(competitors)
        try:
            loaded_s = timed_run(recipe_command("zero_shot", *args, f"out_dir={loaded_dir}"))
        finally:
            stop(procs)
    slowdown = loaded_s / quiet_s
    return {"env": env, "competitors": competitors, "quiet_s": quiet_s, "loaded_s": loaded_s, "slowdown": slowdown,
            "target_slowdown": TARGET_SLOWDOWN, "met": slowdown <= TARGET_SLOWDOWN}


def run(cfg) -> dict:
    return load_benchmark("small", competitors=cfg.load_competitors, extra=tuple(cfg.zero_shot_overrides))


def format(result: dict) -> str:
    return (
        f"pretraining stage of the main job (recipes/zero_shot.py env={result['env']} scale=quick, data made beforehand): "
        f"quiet {result['quiet_s']:.0f} s, beside {result['competitors']} busy CPU process{'' if result['competitors'] == 1 else 'es'} {result['loaded_s']:.0f} s "
        f"-> slowdown {result['slowdown']:.2f}x (target <= {result['target_slowdown']:g}x): met {result['met']}"
    )
