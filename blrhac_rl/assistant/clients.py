"""Simulated people through the same door as real ones: they play a running server over HTTP, all at once.

The people and their episodes are exactly those of the in-process adaptation protocol
(:func:`~blrhac_rl.evaluation.adaptation.run_protocol`, stationary): the same split, the same batched env and
seed, so the same racks, picks and corrections. A simulated person's choices do not depend on the agent's
proposals (the env places the object where the person wants it), so the env plays every episode first and
each person then works through their own script over HTTP, independently of the others, one
``POST /api/session/step`` per click (the correction of the last object with the next pick). With BLR-HAC
the accuracy per person and episode equals the protocol's; so does Linear's with one person (with several,
the study's batched agent draws its ties from one stream for all people, a session from its own).

``rate`` paces the people as people pace themselves: each click of a person waits for a seeded exponential
think time after the previous one was due (Poisson clicks, ``rate / people`` per person), so the server sees
``rate`` steps/s offered and latency is measured under that load; without it every person clicks as soon as
the previous answer arrives (the server's capacity; latency is then people / throughput by Little's law).
The warm-up episodes (psi runs at every decision) are played and timed apart from the scored ones.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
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


async def _call(client: httpx.AsyncClient, gate: asyncio.Semaphore, method: str, path: str, token=None, body=None):
    headers = {"Authorization": f"Bearer {token}"} if token else None
    async with gate:
        response = await client.request(method, path, json=body, headers=headers)
    if response.status_code >= 400:
        raise ServerError(f"{method} {path}: {response.status_code} {response.text}")
    return response.json()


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


async def simulate(config: SimulateConfig) -> dict[str, Any]:
    """Play ``config.people`` people for warm-up + scored episodes; returns their accuracy (people x episodes),
    the mean per episode, every step request's round trip (ms; scored and warm-up apart), the scored phase's
    wall time and how late the paced clicks were sent (ms behind their schedule)."""
    preset = config.preset
    plays = scripts(config)
    p, w = config.people, config.warmup_episodes
    total = w + config.episodes
    accuracy = torch.zeros((p, total), dtype=torch.float64)
    gate = asyncio.Semaphore(config.concurrency)
    limits = httpx.Limits(max_connections=config.concurrency, max_keepalive_connections=config.concurrency)
    gap = None if config.rate is None else p / config.rate  # mean think time per person (s)
    async with httpx.AsyncClient(base_url=config.url, timeout=config.timeout_s, limits=limits) as client:
        served = await _call(client, gate, "GET", "/api/config")
        if served["preset"] != preset.name:
            raise ConfigError(f"env: the server at {config.url} serves preset {served['preset']!r}, not {preset.name!r}")
        created = await asyncio.gather(*(
            _call(client, gate, "POST", "/api/sessions", body={"seed": config.seed}) for _ in range(p)
        ))
        tokens = [c["token"] for c in created]

        async def person(i: int, episodes: range, latency: list[float], late: list[float]) -> None:
            think = np.random.default_rng(derive_seed(config.seed, "think", i, episodes.start))
            token, due = tokens[i], time.perf_counter()
            for e in episodes:
                rack, objects, corrections = plays[i][e]
                await _call(client, gate, "POST", "/api/session/episodes", token, {"rack": rack})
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
                    answer = await _call(client, gate, "POST", "/api/session/step", token, body)
                    latency.append(1000 * (time.perf_counter() - began))
                    if t < len(objects):
                        hits += answer["proposal"]["location"] == corrections[t]
                accuracy[i, e] = hits / len(objects)

        async def phase(episodes: range) -> tuple[list[float], list[float], float]:
            latency: list[float] = []
            late: list[float] = []
            start = time.perf_counter()
            await asyncio.gather(*(person(i, episodes, latency, late) for i in range(p)))
            return latency, late, time.perf_counter() - start

        warm_latency, _, warm_wall = await phase(range(w))
        latency, late, wall = await phase(range(w, total))
    labels = list(range(1 - w, config.episodes + 1))
    return {
        "url": config.url, "preset": preset.name, "method": served["method"], "people": p, "split": config.split,
        "seed": config.seed, "rate": config.rate, "episodes": labels, "accuracy": accuracy.tolist(),
        "mean_accuracy": accuracy.mean(0).tolist(), "latency_ms": latency, "warmup_latency_ms": warm_latency,
        "late_ms": late, "wall_s": wall, "warmup_wall_s": warm_wall,
        "scored_corrections": p * config.episodes * preset.horizon, "corrections": p * total * preset.horizon,
    }


def run(config: SimulateConfig) -> dict[str, Any]:
    return asyncio.run(simulate(config))
