"""Test-time adaptation protocol (paper Figs 3-4): 20 episodes with each test person, all people in parallel.

*Stationary*: every person keeps their preference for all episodes. *Nonstationary*: after episode
``switch_after`` every person switches, without any signal, to the preference of another person of the same
split (a random derangement, so nobody "switches" to themselves). Each batch element of the batched TorchRL
env is one person, with one agent state per element.
"""

from __future__ import annotations

from typing import Sequence

import torch
from tensordict import TensorDict

from .. import keys
from ..agents.base import Agent
from ..envs.runner import run_episode
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..population import Population
from ..seeding import derive_seed, generator
from .stats import mean_ci

SETTINGS = ("stationary", "nonstationary")
ADAPTATION_COLUMNS = (
    "env", "split", "setting", "method", "episode", "accuracy", "ci_low", "ci_high", "seed_ci_low", "seed_ci_high",
    "people", "seeds",
)
SUMMARY_COLUMNS = ("env", "split", "method", "before_switch", "after_switch", "drop", "final", "recovery")


def check_protocol(setting: str, episodes: int, switch_after: int) -> None:
    if setting not in SETTINGS:
        raise ValueError(f"setting: expected one of {list(SETTINGS)}, got {setting!r}")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 2:
        raise ValueError(f"episodes: expected an integer >= 2, got {episodes!r}")
    if isinstance(switch_after, bool) or not isinstance(switch_after, int) or not 1 <= switch_after < episodes:
        raise ValueError(
            f"switch_episode: expected the last episode before the switch in 1..{episodes - 1}, got {switch_after!r}"
        )


def switch_partners(num_people: int, seed: int) -> torch.Tensor:
    """For every person, the index of a *different* person of the split (a random cyclic shift)."""
    if num_people < 2:
        raise ValueError("nonstationary: needs at least 2 people in the split to switch between")
    offset = int(torch.randint(1, num_people, (1,), generator=generator(seed, "switch")))
    return (torch.arange(num_people) + offset) % num_people


def run_protocol(
    agent: Agent,
    population: Population,
    split: str,
    setting: str = "stationary",
    episodes: int = 20,
    switch_after: int = 10,
    seed: int = 0,
    device: str | torch.device = "cpu",
    num_people: int | None = None,
) -> torch.Tensor:
    """Accuracy (P, E) of ``agent`` with every person of ``split``, episode by episode."""
    check_protocol(setting, episodes, switch_after)
    people = population[split]
    p = len(people) if num_people is None else min(num_people, len(people))
    if agent.batch_size != p:
        raise ValueError(f"agent: built for batch_size {agent.batch_size}, the protocol runs {p} people")
    env = SurfaceRearrangementEnv(
        population.preset, batch_size=p, seed=derive_seed(seed, "adapt", split),
        split=split, population=population, device=device,
    )
    theta = people.theta[:p].to(env.device)
    after = theta[switch_partners(p, derive_seed(seed, split))] if setting == "nonstationary" else theta
    accuracy = torch.zeros((p, episodes), dtype=torch.float64)
    agent.begin()
    for episode in range(episodes):
        current = theta if episode < switch_after else after
        reset = TensorDict({keys.THETA: current}, batch_size=env.batch_size)
        accuracy[:, episode] = run_episode(env, agent.act, reset, learn=agent.learn) / env.preset.horizon
        agent.end_episode()
    return accuracy


def adaptation_rows(env: str, split: str, setting: str, method: str, accuracy: torch.Tensor) -> list[dict]:
    """``adaptation.csv`` rows from accuracy (S seeds, P people, E episodes): CI over people (seeds pooled),
    and over the seeds' means when there are at least 2 seeds."""
    s, p, e = accuracy.shape
    rows = []
    for episode in range(e):
        mean, low, high = mean_ci(accuracy[:, :, episode].reshape(-1))
        seed_low = seed_high = float("nan")
        if s >= 2:
            _, seed_low, seed_high = mean_ci(accuracy[:, :, episode].mean(1))
        rows.append({
            "env": env, "split": split, "setting": setting, "method": method, "episode": episode + 1,
            "accuracy": mean, "ci_low": low, "ci_high": high, "seed_ci_low": seed_low, "seed_ci_high": seed_high,
            "people": p, "seeds": s,
        })
    return rows


def switch_summary(rows: Sequence[dict], switch_after: int) -> list[dict]:
    """Per (env, split, method) of the nonstationary rows: accuracy before/after the switch, drop, recovery."""
    groups: dict[tuple, dict[int, float]] = {}
    for r in rows:
        if r["setting"] == "nonstationary":
            groups.setdefault((r["env"], r["split"], r["method"]), {})[int(r["episode"])] = float(r["accuracy"])
    out = []
    for (env, split, method), acc in groups.items():
        before, after, final = acc[switch_after], acc[switch_after + 1], acc[max(acc)]
        out.append({
            "env": env, "split": split, "method": method, "before_switch": before, "after_switch": after,
            "drop": before - after, "final": final, "recovery": final - after,
        })
    return out
