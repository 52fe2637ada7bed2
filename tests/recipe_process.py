"""Run a recipe script as a real process, as ``python recipes/<name>.py args...`` would, in about 0.1 s
instead of the 3-4 s a fresh interpreter spends importing torch, tensordict, torchrl and hydra.

Each pytest worker starts one :mod:`recipe_server` (a fresh interpreter that imports those once, runs nothing
and holds no threads) and asks it to fork a child per run: the child takes the run's working directory,
environment and argv, runs the script as ``__main__`` (:func:`runpy.run_path`), joins its threads, runs its
exit handlers and exits with the script's code. The recipe's own code path is untouched, its output and exit
code come back as a :class:`subprocess.CompletedProcess`, and what it starts (spawned workers, wandb) are
processes of its own. Runs that must not share the warm interpreter's imports (torchrun, a hidden extra, a
wheel install, import-time checks) use :mod:`subprocess` directly.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
SERVER = Path(__file__).resolve().with_name("recipe_server.py")
_server: subprocess.Popen | None = None


def _start() -> subprocess.Popen:
    global _server
    if _server is None or _server.poll() is not None:
        _server = subprocess.Popen(
            [sys.executable, str(SERVER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
        )
    return _server


def run_recipe(
    name: str, *args: str, cwd, env: dict | None = None, timeout: float | None = None
) -> subprocess.CompletedProcess:
    """``python recipes/<name> args...`` in ``cwd`` with ``env`` (default: this environment with wandb offline
    and one OpenMP thread); raises :class:`subprocess.TimeoutExpired` after ``timeout`` seconds, like
    :func:`subprocess.run`."""
    script = str(RECIPES / name)
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"} if env is None else dict(env)
    server = _start()
    with tempfile.TemporaryDirectory(prefix="recipe-") as tmp:
        out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
        request = {
            "script": script, "args": [str(a) for a in args], "cwd": str(cwd), "env": env,
            "stdout": str(out), "stderr": str(err), "timeout": timeout,
        }
        server.stdin.write(json.dumps(request) + "\n")
        server.stdin.flush()
        line = server.stdout.readline()
        if not line:
            raise RuntimeError(f"recipe_server exited with {server.wait()} while running {name} {list(args)}")
        answer = json.loads(line)
        stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
    argv = [sys.executable, script, *args]
    if answer["timed_out"]:
        raise subprocess.TimeoutExpired(argv, timeout, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(argv, answer["returncode"], stdout, stderr)
