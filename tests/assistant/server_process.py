"""A real server process for the tests that need one (restart, browser, simulated clients)."""

import os
import signal
import socket
import time
from pathlib import Path

import httpx
from recipe_process import StartedRecipe

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python recipes/serve.py ...`` as a process of its own (forked from the warm recipe server, see
    :class:`recipe_process.StartedRecipe`), up once /api/config answers."""

    def __init__(self, *args: str, env: dict[str, str] | None = None):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **(env or {})}
        self.process = StartedRecipe("serve.py", f"port={self.port}", *args, cwd=ROOT, env=env)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"serve.py exited: {self.process.output()}")
            try:
                httpx.get(self.url + "/api/config", timeout=1)
                return
            except httpx.TransportError:
                time.sleep(0.05)
        self.kill()
        raise RuntimeError("serve.py did not answer within 60 s")

    def kill(self) -> None:
        """SIGKILL: no shutdown hook runs, as when the machine loses the process."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)
        self.process.output()

    def terminate(self) -> tuple[int, str]:
        """SIGTERM, as a service manager stops it: its exit code and output."""
        self.process.send_signal(signal.SIGTERM)
        code = self.process.wait(timeout=30)
        return code, self.process.output()
