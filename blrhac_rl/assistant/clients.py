"""Simulated people through the same door as real ones: they play a running server over HTTP, all at once.

The people and their episodes are exactly those of the in-process adaptation protocol
(:func:`~blrhac_rl.evaluation.adaptation.run_protocol`, stationary): the same split, the same batched env and
seed, so the same racks, picks and corrections. A simulated person's choices do not depend on the agent's
proposals (the env places the object where the person wants it), so the env plays every episode first and
each person then works through their own script over HTTP, independently of the others, one
``POST /api/session/step`` per click (the correction of the last object with the next pick). With BLR-HAC
the accuracy per person and episode equals the protocol's; so does Linear's with one person (with several,
the study's batched agent draws its ties from one stream for all people, a session from its own).

``rate`` (clicks/s) paces the people as people pace themselves: each click waits for a seeded exponential
think time after the previous one was due (Poisson clicks, ``rate / people`` per person), so the server sees
``rate`` steps/s offered and latency is measured under that load; without it every person clicks as soon as
the previous answer arrives (the server's capacity; latency is then people / throughput by Little's law).
The warm-up episodes (psi runs at every decision) are played and timed apart from the scored ones.
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any, Callable
from urllib.parse import urlsplit

import h11
import numpy as np
import torch
from tensordict import TensorDict

from .. import keys
from ..envs.runner import HIDDEN
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..errors import ConfigError
from ..population import make_population
from ..seeding import derive_seed
from .config import SimulateConfig


class ServerError(RuntimeError):
    """The server refused a simulated person's request (the message is the server's JSON error)."""


class Connection:
    """One simulated person's keep-alive HTTP/1.1 connection: h11 (the protocol library under httpx and uvicorn)
    over an asyncio stream, one request at a time, as a person's browser keeps one. An ``httpx.AsyncClient``
    shared by 50 people cost 3-5 ms of client CPU per request here (this: 0.2 ms), so on a 2-core machine the
    clients, not the server, set the pace."""

    def __init__(self, url: str, timeout_s: float):
        parsed = urlsplit(url)
        self.host, self.tls = parsed.hostname, parsed.scheme == "https"
        self.port = parsed.port or (443 if self.tls else 80)
        self.authority = parsed.netloc
        self.timeout_s = timeout_s
        self._streams: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        self._h11: h11.Connection | None = None

    async def request(self, method: str, path: str, token: str | None = None, body=None):
        """The JSON answer of ``method path`` (with ``body`` as JSON); :class:`ServerError` on a 4xx/5xx."""
        status, data = await asyncio.wait_for(self._exchange(method, path, token, body), self.timeout_s)
        if status >= 400:
            raise ServerError(f"{method} {path}: {status} {data.decode(errors='replace')}")
        return json.loads(data)

    async def _exchange(self, method, path, token, body) -> tuple[int, bytes]:
        if self._streams is None:
            self._streams = await asyncio.open_connection(self.host, self.port, ssl=self.tls or None)
            self._h11 = h11.Connection(h11.CLIENT)
        reader, writer = self._streams
        conn = self._h11
        payload = b"" if body is None else json.dumps(body).encode()
        headers = [("Host", self.authority), ("Content-Length", str(len(payload)))]
        if body is not None:
            headers.append(("Content-Type", "application/json"))
        if token:
            headers.append(("Authorization", f"Bearer {token}"))
        writer.write(conn.send(h11.Request(method=method, target=path, headers=headers))
                     + (conn.send(h11.Data(data=payload)) if payload else b"") + conn.send(h11.EndOfMessage()))
        status, data = 0, bytearray()
        while True:
            event = conn.next_event()
            if event is h11.NEED_DATA:
                chunk = await reader.read(65536)
                if not chunk:
                    self.close()
                    raise ServerError(f"{method} {path}: the server closed the connection mid-answer")
                conn.receive_data(chunk)
            elif isinstance(event, h11.Response):
                status = event.status_code
            elif isinstance(event, h11.Data):
                data += event.data
            elif isinstance(event, h11.EndOfMessage):
                break
        if conn.our_state is h11.DONE and conn.their_state is h11.DONE:
            conn.start_next_cycle()
        else:  # the server will close this connection: the next request opens another
            self.close()
        return status, bytes(data)

    def close(self) -> None:
        if self._streams is not None:
            self._streams[1].close()
        self._streams = self._h11 = None


def scripts(config: SimulateConfig) -> list[list[tuple[list[int], list[int], list[int]]]]:
    """Per person, per episode (warm-up first): the rack, the objects in pick order and where the person puts
    each, played by the protocol's batched env (any vacant action gives the same episode)."""
    preset = config.preset
    population = make_population(preset, config.seed)
    p = config.people
    env = SurfaceRearrangementEnv(
        preset, batch_size=p, seed=derive_seed(config.seed, "adapt", config.split), split=config.split,
        population=population,
    )
    theta = population[config.split].theta[:p]
    out: list[list] = [[] for _ in range(p)]
    for _ in range(config.warmup_episodes + config.episodes):
        td = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size)).exclude(*HIDDEN)
        racks = [[o for o, c in enumerate(row) for _ in range(c)] for row in td.get(keys.REMAINING).tolist()]
        objects, corrections = [], []
        for _ in range(preset.horizon):
            objects.append(td.get(keys.OBJECT).tolist())
            td.set(keys.ACTION, td.get(keys.ACTION_MASK).long().argmax(-1))
            td = env.step(td)
            corrections.append(td.get(("next", keys.CORRECTION)).tolist())
            td = td.get("next")
        for i in range(p):
            out[i].append((racks[i], [o[i] for o in objects], [c[i] for c in corrections]))
    return out


async def simulate(config: SimulateConfig, on_phase: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Play ``config.people`` people for warm-up + scored episodes; returns their accuracy (people x episodes),
    the mean per episode, every step request's round trip (ms; scored and warm-up apart), the scored phase's
    wall time and how late the paced clicks were sent (ms behind their schedule). ``on_phase`` is called with
    ``"warmup"``, ``"scored"`` and ``"end"`` as the phases begin and end (the benchmark reads the server's CPU
    time there)."""
    preset = config.preset
    plays = scripts(config)
    p, w = config.people, config.warmup_episodes
    total = w + config.episodes
    accuracy = torch.zeros((p, total), dtype=torch.float64)
    gate = asyncio.Semaphore(config.concurrency)
    gap = None if config.rate is None else p / config.rate  # mean think time per person (s)
    people = [Connection(config.url, config.timeout_s) for _ in range(p)]
    try:
        served = await people[0].request("GET", "/api/config")
        if served["preset"] != preset.name:
            raise ConfigError(f"env: the server at {config.url} serves preset {served['preset']!r}, not {preset.name!r}")

        async def call(i: int, method: str, path: str, token=None, body=None):
            async with gate:
                return await people[i].request(method, path, token, body)

        created = await asyncio.gather(*(call(i, "POST", "/api/sessions", body={"seed": config.seed}) for i in range(p)))
        tokens = [c["token"] for c in created]

        async def person(i: int, episodes: range, latency: list[float], late: list[float], done: list[float]) -> float:
            think = np.random.default_rng(derive_seed(config.seed, "think", i, episodes.start))
            token, due = tokens[i], time.perf_counter()
            for e in episodes:
                rack, objects, corrections = plays[i][e]
                await call(i, "POST", "/api/session/episodes", token, {"rack": rack})
                hits = 0
                for t in range(len(objects) + 1):
                    if gap is not None:
                        due += think.exponential(gap)
                        wait = due - time.perf_counter()
                        if wait > 0:
                            await asyncio.sleep(wait)
                        else:
                            late.append(-1000 * wait)
                    body = {"object": objects[t]} if t < len(objects) else {}
                    if t:
                        body["location"] = corrections[t - 1]
                    began = time.perf_counter()
                    answer = await call(i, "POST", "/api/session/step", token, body)
                    latency.append(1000 * (time.perf_counter() - began))
                    if t:
                        done.append(time.perf_counter())
                    if t < len(objects):
                        hits += answer["proposal"]["location"] == corrections[t]
                accuracy[i, e] = hits / len(objects)
            return time.perf_counter()

        async def phase(episodes: range) -> tuple[list[float], list[float], float, float]:
            """Round trips, late sends, wall time, and the corrections/s completed while every person was still
            playing (the tail, where the last people finish alone, would understate a paced rate)."""
            latency: list[float] = []
            late: list[float] = []
            done: list[float] = []
            start = time.perf_counter()
            finished = await asyncio.gather(*(person(i, episodes, latency, late, done) for i in range(p)))
            first = min(finished, default=start)
            sustained = sum(d <= first for d in done) / (first - start) if first > start else float("nan")
            return latency, late, time.perf_counter() - start, sustained

        mark = on_phase or (lambda name: None)
        mark("warmup")
        warm_latency, _, warm_wall, _ = await phase(range(w))
        mark("scored")
        latency, late, wall, sustained = await phase(range(w, total))
        mark("end")
    finally:
        for connection in people:
            connection.close()
    labels = list(range(1 - w, config.episodes + 1))
    return {
        "url": config.url, "preset": preset.name, "method": served["method"], "people": p, "split": config.split,
        "seed": config.seed, "rate": config.rate, "episodes": labels, "accuracy": accuracy.tolist(),
        "mean_accuracy": accuracy.mean(0).tolist(), "latency_ms": latency, "warmup_latency_ms": warm_latency,
        "late_ms": late, "wall_s": wall, "warmup_wall_s": warm_wall, "sustained_corrections_per_s": sustained,
        "scored_corrections": p * config.episodes * preset.horizon, "corrections": p * total * preset.horizon,
    }


def run(config: SimulateConfig) -> dict[str, Any]:
    return asyncio.run(simulate(config))
