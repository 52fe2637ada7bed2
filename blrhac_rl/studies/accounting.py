"""Compute accounting per method (``compute.csv``): FLOPs and batch-1 latency of one decision and one update.

Each agent says what its decision and its update are (:meth:`~blrhac_rl.agents.base.Agent.cost_calls`): for
Linear and BLR-HAC the update is the online rule alone (BLR-HAC's ``learn`` also appends the step to psi's
history, bookkeeping for the next decision), for the Online Transformer it is ``end_episode`` (its SGD steps over
the data collected from the person so far). Measured after ``warm_episodes`` episodes with one test person, so
histories and the Online Transformer's data are of a realistic size.

``flops_decision``/``flops_update`` are FlopCounterMode's counts (matmuls only: 0 for the bilinear rule);
``flops_update_analytic`` counts the rule's elementwise work done sparsely and ``flops_update_dense`` the
O x L subtract-and-scale of applying it densely (:func:`~blrhac_rl.evaluation.compute.count_update_flops`).
"""

from __future__ import annotations

from typing import Callable

from tensordict import TensorDict

from .. import keys
from ..agents.base import Agent
from ..envs.runner import run_episode
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..evaluation.compute import count_flops, count_update_flops
from ..population import Population
from ..timing import latency_us

COUNTER = "torch.utils.flop_counter.FlopCounterMode"
COMPUTE_COLUMNS = (
    "env", "method", "flops_decision", "flops_update", "flops_update_analytic", "flops_update_dense", "latency_decision_us",
    "latency_decision_p99_us", "latency_update_us", "latency_update_p99_us", "counter",
)


def play(agent: Agent, env: SurfaceRearrangementEnv, theta, episodes: int) -> None:
    """``episodes`` episodes of ``agent`` with the people ``theta``, learning as in the protocol."""
    for _ in range(episodes):
        run_episode(env, agent.act, TensorDict({keys.THETA: theta}, batch_size=env.batch_size), learn=agent.learn)
        agent.end_episode()


def compute_row(
    method: str,
    population: Population,
    make_agent: Callable[[int], Agent],
    seed: int,
    warm_episodes: int = 3,
    repeats: int = 50,
) -> dict:
    """One ``compute.csv`` row for ``method`` on the population's preset (batch 1, CPU)."""
    preset = population.preset
    agent = make_agent(1)
    env = SurfaceRearrangementEnv(preset, batch_size=1, seed=seed, split="test", population=population)
    theta = population["test"].theta[:1]
    agent.begin()
    play(agent, env, theta, warm_episodes)
    obs = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size))
    stepped = env.step(agent.act(obs.clone()))
    calls = agent.cost_calls(obs, stepped)
    flops_decision = count_flops(calls["decision"])
    lat_decision = latency_us(calls["decision"], warmup=5, repeats=repeats, no_grad=True)
    analytic = dense = float("nan")
    if agent.update_rule is not None:
        counts = count_update_flops(agent.update_rule, preset.num_objects, preset.num_locations)
        analytic, dense = counts["analytic"], counts["dense_apply"]
    flops_update = count_flops(calls["update"])
    lat_update = latency_us(calls["update"], warmup=1, repeats=max(3, repeats // 10) if agent.heavy_update else repeats)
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
