"""Simulated people through the same door as real ones: they play a running server over HTTP, all at once.

The people and their episodes are exactly those of the in-process adaptation protocol
(:func:`~blrhac_rl.evaluation.adaptation.run_protocol`, stationary): the same split, the same batched env and
seed, so the same objects and picks; only the agent's side goes over HTTP, one session per person. Each step,
every person's proposal request is in flight at once, then every correction. With BLR-HAC the accuracy per
person and episode equals the protocol's; so does Linear's with one person (with several, the study's batched
agent draws its ties from one stream for all people, a session from its own).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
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


def _racks(observation: TensorDict) -> list[list[int]]:
    """Every person's episode objects (types) from the first observation's remaining counts."""
    return [[o for o, c in enumerate(row) for _ in range(c)] for row in observation.get(keys.REMAINING).tolist()]


async def simulate(config: SimulateConfig) -> dict[str, Any]:
    """Play ``config.people`` people for warm-up + scored episodes; returns their accuracy (people x episodes),
    the mean per episode, and every propose + correct round trip's latency (ms)."""
    preset = config.preset
    population = make_population(preset, config.seed)
    p = config.people
    env = SurfaceRearrangementEnv(
        preset, batch_size=p, seed=derive_seed(config.seed, "adapt", config.split), split=config.split,
        population=population,
    )
    theta = population[config.split].theta[:p]
    total = config.warmup_episodes + config.episodes
    accuracy = torch.zeros((p, total), dtype=torch.float64)
    latency: list[float] = []
    gate = asyncio.Semaphore(config.concurrency)
    limits = httpx.Limits(max_connections=config.concurrency, max_keepalive_connections=config.concurrency)
    async with httpx.AsyncClient(base_url=config.url, timeout=config.timeout_s, limits=limits) as client:
        served = await _call(client, gate, "GET", "/api/config")
        if served["preset"] != preset.name:
            raise ConfigError(f"env: the server at {config.url} serves preset {served['preset']!r}, not {preset.name!r}")
        created = await asyncio.gather(*(
            _call(client, gate, "POST", "/api/sessions", body={"seed": config.seed}) for _ in range(p)
        ))
        tokens = [c["token"] for c in created]
        start = time.perf_counter()

        async def round_trip(token: str, obj: int, step: dict) -> int:
            begun = time.perf_counter()
            proposal = await _call(client, gate, "POST", "/api/session/propose", token, {"object": obj})
            step["began"] = begun
            return proposal["location"]

        for episode in range(total):
            td = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size)).exclude(*HIDDEN)
            await asyncio.gather(*(
                _call(client, gate, "POST", "/api/session/episodes", t, {"rack": rack})
                for t, rack in zip(tokens, _racks(td))
            ))
            correct = torch.zeros(p, dtype=torch.float64)
            for _ in range(preset.horizon):
                marks = [{} for _ in range(p)]
                objects = td.get(keys.OBJECT).tolist()
                actions = await asyncio.gather(*(round_trip(t, o, m) for t, o, m in zip(tokens, objects, marks)))
                td.set(keys.ACTION, torch.tensor(actions, dtype=torch.long))
                td = env.step(td)
                corrections = td.get(("next", keys.CORRECTION)).tolist()

                async def send(token, location, mark):
                    await _call(client, gate, "POST", "/api/session/correct", token, {"location": location})
                    latency.append(1000 * (time.perf_counter() - mark["began"]))

                await asyncio.gather(*(send(t, c, m) for t, c, m in zip(tokens, corrections, marks)))
                correct += td.get(("next", keys.REWARD)).squeeze(-1).double()
                td = td.get("next")
            accuracy[:, episode] = correct / preset.horizon
        wall = time.perf_counter() - start
    labels = list(range(1 - config.warmup_episodes, config.episodes + 1))
    return {
        "url": config.url, "preset": preset.name, "method": served["method"], "people": p, "split": config.split,
        "seed": config.seed, "episodes": labels, "accuracy": accuracy.tolist(),
        "mean_accuracy": accuracy.mean(0).tolist(), "latency_ms": latency, "wall_s": wall,
        "corrections": len(latency),
    }


def run(config: SimulateConfig) -> dict[str, Any]:
    return asyncio.run(simulate(config))
