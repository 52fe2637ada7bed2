"""Compute accounting per method (``compute.csv``): FLOPs and batch-1 latency of one decision and one update.

A *decision* is ``agent.act`` on one observation; an *update* is what the method does to adapt: for Linear and
BLR-HAC one ``agent.update`` (the online rule on theta_hat; BLR-HAC's ``learn`` also appends the step to psi's
history, bookkeeping for the next decision), for the Online Transformer one ``end_episode`` (its SGD steps over
the data collected from the person so far). Measured after ``warm_episodes`` episodes with one
test person, so histories and the Online Transformer's data are of a realistic size.

``flops_decision``/``flops_update`` are FlopCounterMode's counts (matmuls only: 0 for the bilinear rule);
``flops_update_analytic`` counts the rule's elementwise work done sparsely and ``flops_update_dense`` the
O x L subtract-and-scale of applying it densely, as :func:`~blrhac_rl.evaluation.compute.count_update_flops`
documents.
"""

from __future__ import annotations

from typing import Callable

import torch
from tensordict import TensorDict

from .. import keys
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..population import Population
from ..presets import Preset
from .compute import count_flops, count_update_flops, latency_us

COUNTER = "torch.utils.flop_counter.FlopCounterMode"
COMPUTE_COLUMNS = (
    "env", "method", "flops_decision", "flops_update", "flops_update_analytic", "flops_update_dense", "latency_decision_us",
    "latency_decision_p99_us", "latency_update_us", "latency_update_p99_us", "counter",
)


def _play(agent, env: SurfaceRearrangementEnv, theta: torch.Tensor, episodes: int) -> None:
    for _ in range(episodes):
        td = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size))
        for _ in range(env.preset.horizon):
            td = env.step(agent.act(td))
            agent.learn(td)
            td = td["next"]
        agent.end_episode()


def compute_row(
    preset: Preset,
    method: str,
    population: Population,
    make_agent: Callable[[int], object],
    update_rule: str = "perceptron",
    warm_episodes: int = 3,
    repeats: int = 50,
) -> dict:
    """One ``compute.csv`` row for ``method`` on ``preset`` (batch 1, CPU)."""
    agent = make_agent(1)
    env = SurfaceRearrangementEnv(preset, batch_size=1, seed=0, split="test", population=population)
    theta = population["test"].theta[:1]
    agent.begin()
    _play(agent, env, theta, warm_episodes)
    obs = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size))
    decide = lambda: agent.act(obs.clone())  # noqa: E731
    flops_decision = count_flops(decide)
    lat_decision = latency_us(decide, warmup=5, repeats=repeats, no_grad=True)
    stepped = env.step(agent.act(obs.clone()))
    if method == "online_transformer":
        update = agent.end_episode
        update_repeats = max(3, repeats // 10)
        analytic = dense = float("nan")
    else:
        update = lambda: agent.update(stepped)  # noqa: E731
        update_repeats = repeats
        counts = count_update_flops(update_rule, preset.num_objects, preset.num_locations)
        analytic, dense = counts["analytic"], counts["dense_apply"]
    flops_update = count_flops(update)
    lat_update = latency_us(update, warmup=1, repeats=update_repeats)
    return {
        "env": preset.name,
        "method": method,
        "flops_decision": flops_decision,
        "flops_update": flops_update,
        "flops_update_analytic": analytic,
        "flops_update_dense": dense,
        "latency_decision_us": lat_decision["median"],
        "latency_decision_p99_us": lat_decision["p99"],
        "latency_update_us": lat_update["median"],
        "latency_update_p99_us": lat_update["p99"],
        "counter": COUNTER,
    }
