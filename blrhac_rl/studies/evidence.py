"""Small experiments the report cites where our numbers differ from the paper's (evidence, not guesses).

* ``population_rows``: how far the held-out *far* mode is from the others, against the next-farthest mode. The
  ``test_far`` split is only "far" by that margin; where it is small, far people are barely harder than test
  people.
* ``linear_alpha_rows``: the Linear baseline from zeros under the paper's alpha sweep {1, 5, 10}. The perceptron
  rule from theta_hat = 0 makes theta_hat = alpha x (a sum of +-1 updates), and the argmax is invariant to that
  positive scale, so the sweep cannot change a single decision; the rows show whether it does (every decision
  compared with the first alpha's).
* ``authors_switch_rows``: the nonstationary protocol of BLR-HAC and Linear (test split, the study's first
  protocol seed) under our settings and under the authors' switching evaluator's (issue 16): alpha = 1 (their
  ``eval_online_switching`` has no step size; fact 6), their warm start (sum / (decisions - 1), no step during
  the warm-up; fact 3), and both; the drop at the switch of each.
"""

from __future__ import annotations

import dataclasses

import torch

from .. import keys
from ..agents.methods import identity, make_agent
from ..evaluation.adaptation import block_batch, run_protocol
from ..population import Population
from ..seeding import derive_seed

LINEAR_ALPHAS = (1.0, 5.0, 10.0)
POPULATION_COLUMNS = ("env", "seed", "far_mode", "far_distance", "next_distance", "margin")
#: ``update`` (and ``loss``): the rows' online rule (and psi's pretraining loss), last
ALPHA_COLUMNS = ("env", "seed", "method", "lr", "accuracy", "people", "same_decisions_as_first", "update")
SWITCH_COLUMNS = ("env", "seed", "method", "protocol", "lr", "warm_start_init", "before_switch", "after_switch", "drop",
                  "final", "people", "loss", "update")
#: The authors' switching evaluator's settings (issue 16, facts 3 and 6), alone and together, over ours.
SWITCH_OPTIONS = {
    "ours": {},
    "authors_alpha": {"lr": 1.0},
    "authors_warm_start": {"warm_start_init": "authors_sum"},
    "authors": {"lr": 1.0, "warm_start_init": "authors_sum"},
}


def population_rows(population: Population, seed: int) -> list[dict]:
    """Mean Frobenius distance of every mode centre to the others: the far mode's, the next largest, the ratio
    (none for a population without modes: Housekeep's)."""
    if population.centres is None:
        return []
    centres = population.centres.flatten(1).double()
    dist = torch.cdist(centres, centres)
    mean = dist.sum(1) / (len(centres) - 1)
    order = mean.argsort(descending=True)
    far, nxt = float(mean[order[0]]), float(mean[order[1]])
    return [{
        "env": population.preset.name, "seed": seed, "far_mode": int(order[0]), "far_distance": far,
        "next_distance": nxt, "margin": far / nxt - 1.0,
    }]


def linear_alpha_rows(cfg, preset, population: Population, params, seed: int, alphas=LINEAR_ALPHAS) -> list[dict]:
    """Linear from zeros, stationary test protocol, for every alpha of the paper's sweep (``alphas``): its mean
    accuracy over the scored episodes and whether it made every decision (every person's location at every step,
    the warm-up's included) the first alpha made."""
    protocol = params.protocol("stationary")
    people = min(params.num_people, len(population["test"]))
    rows, first = [], None
    for alpha in alphas:
        agent = make_agent(
            "linear", preset, people, params=dataclasses.replace(params, lr=alpha), seed=derive_seed(seed, "alpha"),
            device=cfg.torch_device,
        )
        decisions = []
        result = run_protocol(agent, population, "test", protocol, seed=derive_seed(seed, "alpha"), device=cfg.torch_device,
                              num_people=people, on_step=lambda episode, t, td: decisions.append(td[keys.ACTION].clone()))
        acc = result.accuracy[:, protocol.warmup_episodes:]
        decisions = torch.stack(decisions)
        first = decisions if first is None else first
        rows.append({
            "env": preset.name, "seed": seed, "method": "linear", "lr": alpha, "accuracy": float(acc.mean()),
            "people": people, "same_decisions_as_first": bool(torch.equal(decisions, first)), "update": params.update,
        })
    return rows


def authors_switch_rows(cfg, preset, population: Population, params, seed: int, checkpoints) -> list[dict]:
    """BLR-HAC's and Linear's drop at the switch under each of :data:`SWITCH_OPTIONS` (see the module doc); the
    ``ours`` rows repeat the study's own runs (same protocol and agent seeds), so they equal its switch table."""
    people = min(params.num_people, len(population["test"]))
    run_seed = derive_seed(seed, "protocol", 0)
    rows = []
    for method in ("blrhac", "linear"):
        protocol = params.protocol("nonstationary", method)
        before, after = protocol.warmup_episodes + protocol.switch_after - 1, protocol.warmup_episodes + protocol.switch_after
        for name, options in SWITCH_OPTIONS.items():
            varied = dataclasses.replace(params, **options)
            batch = block_batch(people, protocol.block)
            agent = make_agent(method, preset, batch, params=varied, checkpoints=checkpoints, model_config=cfg.model,
                               seed=derive_seed(run_seed, "agent", method), device=cfg.torch_device)
            acc = run_protocol(agent, population, "test", protocol, seed=run_seed, device=cfg.torch_device,
                               num_people=people).accuracy.mean(0)
            rows.append({
                "env": preset.name, "seed": seed, "method": method, "protocol": name, "lr": varied.lr,
                "warm_start_init": varied.warm_start_init, "before_switch": float(acc[before]),
                "after_switch": float(acc[after]), "drop": float(acc[before] - acc[after]), "final": float(acc[-1]),
                "people": people, **identity(method, varied),
            })
    return rows
