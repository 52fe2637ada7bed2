"""Compute accounting per method (``compute.csv``): FLOPs and batch-1 latency of a decision and an update.

Each agent says what its decision costs (:meth:`~blrhac_rl.agents.base.Agent.cost_calls`): ``policy``, the
bilinear policy on its current estimate, which every decision runs; ``psi``, one forward of its network, which
some decisions add (BLR-HAC's warm-up, every decision of ``every_step`` and of the Online Transformer); and
``update``: for Linear and BLR-HAC the online rule alone, for the Online Transformer ``end_episode`` (its SGD
steps on the last K decisions). The whole protocol (warm-up + scored episodes) is played first with one test
person, counting the decisions that ran the network, so that

    decision cost = policy + psi_share x psi,   psi_share = network calls / decisions over the protocol,

is the per-decision cost amortised over the protocol, and the measured parts are those of an agent that has
finished it (BLR-HAC's policy after the warm-up is the bilinear argmax alone).

``flops_*`` are FlopCounterMode's counts (matmuls only: 0 for the bilinear rule); ``flops_update_analytic``
counts the rule's elementwise work done sparsely and ``flops_update_dense`` the O x L subtract-and-scale of
applying it densely (:func:`~blrhac_rl.evaluation.compute.count_update_flops`). ``paper_*`` are the paper's
stated figures (:mod:`blrhac_rl.report.paper`).
"""

from __future__ import annotations

from typing import Callable

from tensordict import TensorDict

from .. import keys
from ..agents.base import Agent
from ..envs.runner import run_episode
from ..envs.torchrl_env import SurfaceRearrangementEnv
from ..evaluation.adaptation import Protocol
from ..evaluation.compute import count_flops, count_update_flops
from ..population import Population
from ..report import paper
from ..timing import latency_us

COUNTER = "torch.utils.flop_counter.FlopCounterMode"
COMPUTE_COLUMNS = (
    "env", "method", "psi_share", "flops_decision", "flops_policy", "flops_psi", "flops_update", "flops_update_analytic",
    "flops_update_dense", "latency_decision_us", "latency_policy_us", "latency_policy_p99_us", "latency_psi_us",
    "latency_update_us", "latency_update_p99_us", "paper_flops_decision", "paper_flops_update", "counter",
    "loss", "update",  # the method's identity beside its name (agents.methods.identity)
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
    protocol: Protocol = Protocol(),
    repeats: int = 50,
    identity: dict | None = None,
) -> dict:
    """One ``compute.csv`` row for ``method`` on the population's preset (batch 1, CPU), with the method's
    ``identity`` columns (``agents.methods.identity``: its psi's loss, its rule; ``-`` each when not given)."""
    preset = population.preset
    agent = make_agent(1)
    env = SurfaceRearrangementEnv(preset, batch_size=1, seed=seed, split="test", population=population)
    theta = population["test"].theta[:1]
    agent.begin()
    play(agent, env, theta, protocol.total_episodes)
    share = agent.psi_calls / max(agent.decisions, 1)
    obs = env.reset(TensorDict({keys.THETA: theta}, batch_size=env.batch_size)).exclude(keys.THETA)
    stepped = env.step(agent.act(obs.clone()))
    calls = agent.cost_calls(obs, stepped)
    flops_policy = count_flops(calls["policy"])
    lat_policy = latency_us(calls["policy"], warmup=5, repeats=repeats, no_grad=True)
    flops_psi = lat_psi = 0.0
    if "psi" in calls:
        flops_psi = count_flops(calls["psi"])
        lat_psi = latency_us(calls["psi"], warmup=2, repeats=max(5, repeats // 5), no_grad=True)["median"]
    analytic = dense = float("nan")
    if agent.update_rule is not None:
        counts = count_update_flops(agent.update_rule, preset.num_objects, preset.num_locations)
        analytic, dense = counts["analytic"], counts["dense_apply"]
    flops_update = count_flops(calls["update"])
    lat_update = latency_us(calls["update"], warmup=1, repeats=max(3, repeats // 10) if agent.heavy_update else repeats)
    return {
        "env": preset.name,
        "method": method,
        "psi_share": share,
        "flops_decision": flops_policy + share * flops_psi,
        "flops_policy": flops_policy,
        "flops_psi": flops_psi,
        "flops_update": flops_update,
        "flops_update_analytic": analytic,
        "flops_update_dense": dense,
        "latency_decision_us": lat_policy["median"] + share * lat_psi,
        "latency_policy_us": lat_policy["median"],
        "latency_policy_p99_us": lat_policy["p99"],
        "latency_psi_us": lat_psi,
        "latency_update_us": lat_update["median"],
        "latency_update_p99_us": lat_update["p99"],
        **paper.compute(method, preset.num_objects, preset.num_locations),
        "counter": COUNTER,
        "loss": (identity or {}).get("loss", "-"),
        "update": (identity or {}).get("update", "-"),
    }
