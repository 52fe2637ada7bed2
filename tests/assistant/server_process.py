"""A real server process for the tests that need one (restart, browser, simulated clients)."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python recipes/serve.py ...`` as a child process, up once /api/config answers."""

    def __init__(self, *args: str, env: dict[str, str] | None = None):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **(env or {})}
        self.process = subprocess.Popen(
            [sys.executable, str(ROOT / "recipes" / "serve.py"), f"port={self.port}", *args],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"serve.py exited: {self.process.stdout.read()}")
            try:
                httpx.get(self.url + "/api/config", timeout=1)
                return
            except httpx.TransportError:
                time.sleep(0.2)
        self.kill()
        raise RuntimeError("serve.py did not answer within 60 s")

    def kill(self) -> None:
        """SIGKILL: no shutdown hook runs, as when the machine loses the process."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
        self.process.wait(timeout=30)
        self.process.stdout.close()

    def terminate(self) -> tuple[int, str]:
        """SIGTERM, as a service manager stops it: its exit code and output."""
        self.process.send_signal(signal.SIGTERM)
        code = self.process.wait(timeout=30)
        output = self.process.stdout.read()
        self.process.stdout.close()
        return code, output
