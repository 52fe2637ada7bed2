"""Every adaptation method on a preset whose locations hold several objects (SHELVES: 3 locations of 2 places,
5 objects per episode, more objects than locations): agents only ever place at a location with a free place,
estimates per step index span the episode's decisions, and the protocols (stationary, switch, the authors'
blocks) run whole. Models are tiny ones pretrained on SHELVES itself."""

import dataclasses

import pytest
import torch

from blrhac_rl import keys
from blrhac_rl.agents import METHODS, AgentParams, make_agent, population_theta
from blrhac_rl.checkpoint import load_model
from blrhac_rl.evaluation.adaptation import Protocol, run_protocol, run_protocols
from blrhac_rl.population import make_population
from capacity_presets import SHELVES
from conftest import SHALLOW, TINY, TRANSFORMER
from tiny_models import train_tiny

B = 8
PARAMS = AgentParams(ot_lr=1e-3, bayes_precision=1.0)


@pytest.fixture(scope="module")
def shelves_checkpoints(tmp_path_factory):
    root = tmp_path_factory.mktemp("agents-shelves")
    models = {"transformer-prior": TRANSFORMER, "shallow_linear-prior": SHALLOW,
              "transformer-prior_bayes": dataclasses.replace(TRANSFORMER, head="prior_bayes")}
    return {key: train_tiny(SHELVES, cfg, root, TINY, 20, eval_windows=64) for key, cfg in models.items()}


def _legal_and_full(seen):
    """An on_step hook: every placement goes to a location with a free place, and the mask is free > 0."""
    def on_step(episode, t, td):
        rows = torch.arange(td.batch_size[0])
        assert td[keys.ACTION_MASK][rows, td[keys.ACTION]].all()
        assert torch.equal(td[keys.ACTION_MASK], td[keys.FREE] > 0)
        assert torch.equal(td["next", keys.FREE].sum(-1), td[keys.FREE].sum(-1) - 1)
        seen.append(int(td[keys.FREE].max()))
    return on_step


@pytest.mark.cost(20)
@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_runs_the_protocols_on_a_preset_with_capacities(method, shelves_checkpoints):
    population = make_population(SHELVES, 0)
    seen = []
    agent = make_agent(method, SHELVES, B, params=PARAMS, checkpoints=shelves_checkpoints, seed=0)
    stationary, switch = run_protocols(
        agent, population, "test", [Protocol("stationary", 3, 1, warmup_episodes=1), Protocol("nonstationary", 3, 1, warmup_episodes=1)],
        seed=0, num_people=B, on_step=_legal_and_full(seen),
    )
    for result in (stationary, switch):
        assert result.accuracy.shape == (B, 4)
        assert ((result.accuracy >= 0) & (result.accuracy <= 1)).all()
        # an episode is N = 5 decisions, not L = 3: accuracies are multiples of 1/5
        assert torch.allclose(result.accuracy * 5, (result.accuracy * 5).round(), atol=1e-6)
    assert max(seen) == 2  # a location with two free places was on offer


@pytest.mark.parametrize("method, params", [
    ("linear", {"theta_index": "step"}), ("blrhac", {"theta_index": "step"}),
    ("blrhac", {"theta_index": "step", "warm_start_init": "authors"}), ("online_transformer", {"ot_acting": "step_table"}),
], ids=["linear-step", "blrhac-step", "blrhac-step-authors", "ot-step_table"])
def test_estimates_per_step_index_span_the_episodes_decisions(method, params, shelves_checkpoints):
    """One estimate per step index (the authors' evaluators): an episode of SHELVES has up to 6 decisions (its
    places), 5 of them played here, more than its 3 locations."""
    agent = make_agent(method, SHELVES, B, params=dataclasses.replace(PARAMS, **params), checkpoints=shelves_checkpoints)
    steps = agent.table.shape[1] if method == "online_transformer" else agent.state_shape()[1]
    assert steps == SHELVES.num_places == 6
    result = run_protocol(agent, make_population(SHELVES, 0), "test", Protocol("stationary", 3, 1, warmup_episodes=1),
                          num_people=B)
    assert result.accuracy.shape == (B, 4)
    if method == "linear":  # each step index learned from its own decisions: steps 0..4 moved, step 5 never
        moved = agent.theta_hat.flatten(2).abs().sum(-1)
        assert (moved[:, :5].sum(0) > 0).all() and (moved[:, 5] == 0).all()


def test_population_init_reads_an_empty_rack_of_every_place(shelves_checkpoints):
    shallow = load_model(shelves_checkpoints["shallow_linear-prior"], SHELVES)
    theta = population_theta(shallow)
    assert theta.shape == (4, 3) and torch.isfinite(theta).all()
    agent = make_agent("linear_population", SHELVES, B, checkpoints=shelves_checkpoints)
    assert torch.equal(agent.theta_hat, theta.expand(B, 4, 3))


def test_blocks_protocol_and_an_online_transformer_fine_tune(shelves_checkpoints):
    """The authors' blocks (people in turn within a batch element) and the fine-tuning's windows of 6-cell racks."""
    agent = make_agent("online_transformer", SHELVES, 2, params=PARAMS, checkpoints=shelves_checkpoints)
    protocol = Protocol("nonstationary", 4, 2, warmup_episodes=0, block=2)
    result = run_protocol(agent, make_population(SHELVES, 0), "test", protocol, num_people=4)
    assert torch.isfinite(result.accuracy).all() and agent.last_loss is not None
