"""The assistant's speed and memory figures (``recipes/benchmark.py sections=[assistant]``); measured, never
asserted by tests. Metric names carry the ``serve/`` prefix.

Latency and throughput, 50 simulated people (:mod:`.clients`) against one ``recipes/serve.py`` process on
``large``, BLR-HAC, one ``POST /api/session/step`` (correct + propose) per click:

* paced (the targets): the people think between clicks, seeded exponential think times offering ``rate``
  (1,000) corrections/s in all. Closed-loop clients without think time cannot show both figures at once: by
  Little's law their latency is people / throughput (50 ms at 1,000/s) whatever the server does. Reported:
  step round trip p50 / p99 after the warm-up, the completed corrections/s (keeping up means the offered
  rate; counted while every person is still playing, since the last people finish alone) and how late
  clicks were sent behind their schedule (a server or a client that cannot keep up shows here).
* half rate: the same at ``rate / 2``, where a server short of the rate still shows its latency unqueued.
* saturated: the same people with no think time, the server's capacity in corrections/s.
* the warm-up episode (psi runs at every decision) is timed apart in both runs; afterwards every step is
  counted in SQLite.

Then the server's RSS with ``live_sessions`` sessions in memory (each has begun an episode and holds a
proposal), and exporting ``export_episodes`` recorded episodes of ``large`` as a dataset.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

from ..data.generate import DatasetScale
from ..modules.model import ModelConfig
from ..presets import load_preset
from ..timing import latency_summary
from ..training.config import LoggerConfig, PretrainConfig, TrainConfig
from ..training.pretrain import pretrain
from .clients import simulate
from .config import ExportConfig, SimulateConfig
from .export import export_sessions
from .store import Store

RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _start_server(log, *args: str) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    path = os.pathsep.join(filter(None, (str(RECIPES.parent), os.environ.get("PYTHONPATH"))))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    process = subprocess.Popen([sys.executable, str(RECIPES / "serve.py"), f"port={port}", *args], env=env,
                               stdout=subprocess.DEVNULL, stderr=log, text=True)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"serve.py exited (its log: {log.name})")
        try:
            httpx.get(url + "/api/config", timeout=1)
            return process, url
        except httpx.TransportError:
            time.sleep(0.2)
    process.kill()
    raise RuntimeError("serve.py did not start")


def _checkpoint(preset: str, root: Path) -> Path:
    """A transformer/prior model of the default size (d 32, 2 layers, K 50) trained briefly: latency does not
    depend on how well it predicts."""
    out = root / "model"
    pretrain(PretrainConfig(
        env=preset, model=ModelConfig(backbone="transformer", head="prior"), data_dir=str(root / "data"),
        out_dir=str(out), scale=DatasetScale.of("bench", train=(20, 2), others=(4, 2)), device="cpu",
        train=TrainConfig(max_steps=4, eval_interval=2, eval_windows=16), logger=LoggerConfig(backends=["csv"]),
        progress=False,
    ))
    return out / "best.pt"


async def _fill_sessions(url: str, count: int, horizon: int, concurrency: int = 50) -> None:
    """``count`` sessions, each with a begun episode and a pending proposal (what a live person holds)."""
    gate = asyncio.Semaphore(concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=60) as client:
        async def one(i: int):
            async with gate:
                token = (await client.post("/api/sessions", json={})).json()["token"]
                h = {"Authorization": f"Bearer {token}"}
                rack = (await client.post("/api/session/episodes", json={}, headers=h)).json()["rack"]
                await client.post("/api/session/step", json={"object": rack[0]}, headers=h)

        await asyncio.gather(*(one(i) for i in range(count)))


def _fake_recording(db: Path, preset, episodes: int, seed: int = 0) -> None:
    """``episodes`` finished episodes of valid placements, written straight into a sessions database (what the
    export reads; how the steps got there does not matter to its speed)."""
    store = Store(db, meta={"preset": preset.to_dict(), "method": "blrhac"})
    rng = np.random.default_rng(seed)
    n, o, l = preset.horizon, preset.num_objects, preset.num_locations
    people = max(2, episodes // 20)
    with store.transaction():
        store.db.executemany("INSERT INTO sessions VALUES (?, '', 0, 0, '{}', 0)", [(f"p{i}",) for i in range(people)])
        episode_rows, step_rows = [], []
        for e in range(episodes):
            sid, index = f"p{e % people}", e // people
            objects = rng.integers(o, size=n)
            where = rng.permutation(np.repeat(np.arange(l), preset.capacities))[:n]  # no location past its capacity
            proposal = np.where(rng.random(n) < 0.7, where, rng.integers(l, size=n))
            episode_rows.append((sid, index, json.dumps(objects.tolist()), 0.0, 1.0, int((proposal == where).sum())))
            step_rows.extend((sid, index, t, int(objects[t]), int(proposal[t]), int(where[t]), 0.0, 1.0) for t in range(n))
        store.db.executemany("INSERT INTO episodes VALUES (?, ?, ?, ?, ?, ?)", episode_rows)
        store.db.executemany("INSERT INTO steps VALUES (?, ?, ?, ?, ?, ?, ?, ?)", step_rows)
    store.close()


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def serve_benchmark(
    preset: str = "large", people: int = 50, episodes: int = 4, live_sessions: int = 1000,
    export_episodes: int = 10_000, sync: str = "normal", seed: int = 0, rate: float = 1000.0,
) -> dict:
    """The figures above; ``episodes`` scored episodes per person follow the warm-up one."""
    spec = load_preset(preset)
    out: dict = {"serve/preset": preset, "serve/method": "blrhac", "serve/clients": people, "serve/sync": sync,
                 "serve/offered_corrections_per_s": rate}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        checkpoint = _checkpoint(preset, root)
        db = root / "sessions.sqlite"
        log = open(root / "server.log", "w")
        # its people stand for participants at many addresses: no per-address limit on new sessions
        process, url = _start_server(log, f"env={preset}", f"checkpoint={checkpoint}", f"db={db}", f"sync={sync}",
                                     "session_rate=1000000")
        try:
            corrections = 0
            clicks = rate * (spec.horizon + 1) / spec.horizon  # an episode of N objects is N + 1 step requests
            for name, pace in (("paced", clicks), ("half_rate", clicks / 2), ("saturated", None)):
                cpu = {}
                result = asyncio.run(simulate(
                    SimulateConfig(url=url, env=preset, people=people, episodes=episodes, seed=seed, concurrency=people,
                                   rate=pace),
                    on_phase=lambda phase: cpu.__setitem__(phase, _cpu_s(process.pid)),
                ))
                corrections += result["corrections"]
                steady, warm = latency_summary(result["latency_ms"]), latency_summary(result["warmup_latency_ms"])
                prefix = "serve/" if name == "paced" else f"serve/{name}_"
                out.update({
                    f"{prefix}round_trip_ms_p50": steady["median"], f"{prefix}round_trip_ms_p99": steady["p99"],
                    f"{prefix}warmup_round_trip_ms_p50": warm["median"], f"{prefix}warmup_round_trip_ms_p99": warm["p99"],
                    f"{prefix}corrections": result["scored_corrections"], f"{prefix}wall_s": result["wall_s"],
                    f"{prefix}corrections_per_s": result["sustained_corrections_per_s"],
                    f"{prefix}server_cpu_ms_per_correction": 1000 * (cpu["end"] - cpu["scored"]) / result["scored_corrections"],
                    f"{prefix}warmup_server_cpu_ms_per_correction":
                        1000 * (cpu["scored"] - cpu["warmup"]) / (result["corrections"] - result["scored_corrections"]),
                })
                if pace is not None:
                    late = result["late_ms"]
                    out[f"{prefix}late_clicks"] = len(late)
                    out[f"{prefix}late_ms_p99"] = latency_summary(late)["p99"] if late else 0.0
            out["serve/capacity_corrections_per_s"] = out.pop("serve/saturated_corrections_per_s")
            durable = sqlite3.connect(db).execute("SELECT COUNT(*) FROM steps WHERE correction IS NOT NULL").fetchone()[0]
            out.update({
                "serve/all_corrections": corrections, "serve/durable_steps": durable,
                "serve/every_step_durable": durable == corrections, "serve/rss_mib_after_clients": _rss_mib(process.pid),
            })
            asyncio.run(_fill_sessions(url, live_sessions - 3 * people, spec.horizon))
            out["serve/live_sessions"] = live_sessions
            out["serve/rss_mib_live_sessions"] = _rss_mib(process.pid)
        finally:
            process.kill()
            process.wait()
            log.close()
        recorded = root / "recorded.sqlite"
        _fake_recording(recorded, spec, export_episodes, seed)
        start = time.perf_counter()
        export_sessions(ExportConfig(db=str(recorded), out_dir=str(root / "export")))
        out["serve/export_episodes"] = export_episodes
        out["serve/export_s"] = time.perf_counter() - start
    return out
