"""Run a recipe script as a real process, as ``python recipes/<name>.py args...`` would, in about 0.1 s
instead of the 3-4 s a fresh interpreter spends importing torch, tensordict, torchrl and hydra.

Each pytest worker starts one :mod:`recipe_server` (a fresh interpreter that imports those once, runs nothing
and holds no threads) and asks it to fork a child per run: the child takes the run's working directory,
environment and argv, runs the script as ``__main__`` (:func:`runpy.run_path`), joins its threads, runs its
exit handlers and exits with the script's code. The recipe's own code path is untouched, its output and exit
code come back as a :class:`subprocess.CompletedProcess`, and what it starts (spawned workers, wandb) are
processes of its own. A server (``serve.py``) is started the same way and runs beside the test
(:class:`StartedRecipe`), in about 0.3 s instead of 5; so is torchrun's launcher (its ranks are the fresh
interpreters it starts). Runs that must not share the warm interpreter's imports (a hidden extra, a wheel
install, import-time checks) use :mod:`subprocess` directly.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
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


def _ask(request: dict) -> dict:
    """One request to this worker's recipe server, and its answer."""
    server = _start()
    server.stdin.write(json.dumps(request) + "\n")
    server.stdin.flush()
    line = server.stdout.readline()
    if not line:
        what = request.get("script", f"wait {request.get('wait')}")
        raise RuntimeError(f"recipe_server exited with {server.wait()} while running {what} {request.get('args', '')}")
    return json.loads(line)


def _request(name: str, args, cwd, env: dict | None, stdout: Path, stderr: Path, **extra) -> dict:
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"} if env is None else dict(env)
    return {"script": str(RECIPES / name), "args": [str(a) for a in args], "cwd": str(cwd), "env": env,
            "stdout": str(stdout), "stderr": str(stderr), **extra}


def run_recipe(
    name: str, *args: str, cwd, env: dict | None = None, timeout: float | None = None
) -> subprocess.CompletedProcess:
    """``python recipes/<name> args...`` in ``cwd`` with ``env`` (default: this environment with wandb offline
    and one OpenMP thread); raises :class:`subprocess.TimeoutExpired` after ``timeout`` seconds, like
    :func:`subprocess.run`."""
    with tempfile.TemporaryDirectory(prefix="recipe-") as tmp:
        out, err = Path(tmp) / "stdout", Path(tmp) / "stderr"
        answer = _ask(_request(name, args, cwd, env, out, err, timeout=timeout))
        stdout, stderr = out.read_text(errors="replace"), err.read_text(errors="replace")
    argv = [sys.executable, str(RECIPES / name), *args]
    if answer["timed_out"]:
        raise subprocess.TimeoutExpired(argv, timeout, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(argv, answer["returncode"], stdout, stderr)


class StartedRecipe:
    """``python recipes/<name> args...`` (or any script, by absolute path) running in the background (a server, a
    process holding a lock), forked like :func:`run_recipe`:
    the :class:`subprocess.Popen` calls the tests use (``pid``, ``poll``, ``wait``, ``send_signal``), its stdout
    and stderr together in :attr:`output_path`."""

    def __init__(self, name: str, *args: str, cwd, env: dict | None = None):
        self._tmp = tempfile.TemporaryDirectory(prefix="recipe-")
        self.output_path = Path(self._tmp.name) / "output"
        self.output_path.touch()  # readable before the child has opened it
        self.pid: int = _ask(_request(name, args, cwd, env, self.output_path, self.output_path, start=True))["pid"]
        self.returncode: int | None = None

    def wait(self, timeout: float | None = None) -> int:
        """Its return code (``-signal`` when killed); :class:`subprocess.TimeoutExpired` after ``timeout`` s."""
        if self.returncode is None:
            self.returncode = _ask({"wait": self.pid, "timeout": 1e9 if timeout is None else timeout})["returncode"]
            if self.returncode is None:
                raise subprocess.TimeoutExpired(f"recipe {self.pid}", timeout)
        return self.returncode

    def poll(self) -> int | None:
        try:
            return self.wait(timeout=0)
        except subprocess.TimeoutExpired:
            return None

    def send_signal(self, sig: int) -> None:
        if self.returncode is None:
            os.kill(self.pid, sig)

    def wait_for(self, text: str, timeout: float = 60) -> str:
        """Its output once it holds ``text`` (what a test reads from a child's stdout pipe line by line)."""
        deadline = time.monotonic() + timeout
        while text not in (out := self.output_path.read_text(errors="replace")):
            if self.poll() is not None:
                raise RuntimeError(f"recipe {self.pid} exited with {self.returncode} before printing {text!r}: {self.output()}")
            if time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"recipe {self.pid}", timeout, output=out)
            time.sleep(0.02)
        return out

    def output(self) -> str:
        """What it printed so far; once it has exited, its folder goes."""
        text = self.output_path.read_text(errors="replace")
        if self.returncode is not None:
            self._tmp.cleanup()
        return text
