"""The posterior methods (blrhac_bayes, blrhac_thompson) on the real batched env: the Laplace update written out
by hand, BLR-HAC's warm-started mean, Thompson's samples, the predictive confidence, resets and state."""

import math

import pytest
import torch
from torchrl.envs.utils import step_mdp

from blrhac_rl import keys
from blrhac_rl.agents import BLRHACAgent
from blrhac_rl.agents.bayes import BayesAgent
from blrhac_rl.agents.methods import AgentParams, make_agent
from blrhac_rl.evaluation.adaptation import Protocol, run_protocol
from blrhac_rl.population import make_population
from blrhac_rl.presets import load_preset
from test_blrhac import B, make_env, run_episodes


def laplace_by_hand(mean, precision, obj, mask, corr):
    """The update spelled out per person: softmax over the vacant locations of row a_h, h = p (1 - p),
    precision + h, mean - (p - e_c) / precision."""
    mean, precision = mean.clone(), precision.clone()
    for b in range(mean.shape[0]):
        row = mean[b, obj[b]]
        logits = torch.where(mask[b], row, torch.tensor(-math.inf))
        p = torch.softmax(logits, -1)
        g = p.clone()
        g[corr[b]] -= 1
        precision[b, obj[b]] += p * (1 - p)
        mean[b, obj[b]] -= g / precision[b, obj[b]]
    return mean, precision


def test_each_correction_is_the_laplace_step_of_its_row(transformer):
    env = make_env()
    agent = BayesAgent(transformer, B, prior_precision=0.5)
    agent.begin()
    td = env.reset()
    for _ in range(4):
        td = agent.act(td)
        mean, precision = td["theta_hat"].clone(), agent.precision.clone()
        delta = agent.delta.clone()
        td = env.step(td)
        agent.learn(td)
        expected_mean, expected_precision = laplace_by_hand(mean, precision, td["object"], td["action_mask"], td["next", "correction"])
        torch.testing.assert_close(agent.precision, expected_precision, atol=1e-6, rtol=0)
        torch.testing.assert_close(agent.delta, delta + (expected_mean - mean), atol=1e-5, rtol=0)
        td = step_mdp(td)
    assert bool((agent.precision > 0.5).any()) and bool((agent.precision >= 0.5).all())


def test_its_mean_is_blrhacs_warm_start_before_any_correction(transformer):
    """The posterior mean starts where BLR-HAC starts: psi's estimate on the same history."""
    env = make_env()
    bayes, blrhac = BayesAgent(transformer, B), BLRHACAgent(transformer, B, update="logistic")
    bayes.begin()
    blrhac.begin()
    td = env.reset()
    assert torch.equal(bayes.act(td.clone())["theta_hat"], blrhac.act(td.clone())["theta_hat"])


def test_thompson_acts_on_a_sample_of_the_posterior_and_learns_at_its_mean(transformer):
    env = make_env(batch_size=4)
    agent = BayesAgent(transformer, 4, prior_precision=4.0, thompson=True, seed=3)
    agent.begin()
    td = env.reset()
    draws = []
    for _ in range(200):  # the same decision, sampled again and again: mean and spread of the posterior
        out = agent.act(td.clone())
        draws.append(out["theta_hat"] - agent._mean)
    noise = torch.stack(draws)
    torch.testing.assert_close(noise.std(0).mean(), torch.tensor(0.5), atol=0.03, rtol=0)  # 1 / sqrt(4)
    assert abs(float(noise.mean())) < 0.02
    again = BayesAgent(transformer, 4, prior_precision=4.0, thompson=True, seed=3)
    again.begin()
    assert torch.equal(again.act(td.clone())["theta_hat"], draws[0] + agent._mean)  # seeded: the same first sample
    out = agent.act(td.clone())
    mean, precision, delta = agent._mean.clone(), agent.precision.clone(), agent.delta.clone()
    assert not torch.equal(out["theta_hat"], mean)
    stepped = env.step(out)
    agent.learn(stepped)
    expected, _ = laplace_by_hand(mean, precision, stepped["object"], stepped["action_mask"], stepped["next", "correction"])
    torch.testing.assert_close(agent.delta - delta, expected - mean, atol=1e-5, rtol=0)  # the step taken at the mean


def test_confidence_is_the_probit_predictive_probability_of_the_chosen_location(transformer):
    env = make_env()
    agent = BayesAgent(transformer, B, prior_precision=0.25)
    agent.record_confidence = True
    agent.begin()
    td = agent.act(env.reset())
    rows = torch.arange(B)
    mean, var = td["theta_hat"][rows, td["object"]], 1 / agent.precision[rows, td["object"]]
    scaled = torch.where(td["action_mask"], mean / torch.sqrt(1 + math.pi * var / 8), torch.tensor(-math.inf))
    expected = scaled.softmax(-1)[rows, td["action"]]
    torch.testing.assert_close(td[keys.CONFIDENCE], expected)
    assert bool((td[keys.CONFIDENCE] <= td["logits"].softmax(-1)[rows, td["action"]] + 1e-6).all())  # wider = less sure


def test_new_person_restores_the_prior_of_its_rows_only_and_state_round_trips(transformer):
    env = make_env()
    agent = BayesAgent(transformer, B, prior_precision=0.5)
    run_episodes(env, agent, 2)
    mask = torch.zeros(B, dtype=torch.bool)
    mask[:3] = True
    before = agent.precision.clone()
    agent.new_person(mask)
    assert bool((agent.precision[:3] == 0.5).all()) and torch.equal(agent.precision[3:], before[3:])
    state = agent.state_dict()
    copy = BayesAgent(transformer, B, prior_precision=0.5)
    copy.load_state_dict(state)
    td = env.reset()
    assert torch.equal(copy.act(td.clone())["action"], agent.act(td.clone())["action"])
    with pytest.raises(ValueError, match="precision: expected positive values"):
        copy.load_state_dict({**state, "precision": torch.zeros_like(agent.precision)})


def test_the_methods_are_registered_and_need_their_prior_precision(checkpoints):
    preset = load_preset("small")
    with pytest.raises(ValueError, match="adapt.bayes_precision: not chosen yet"):
        make_agent("blrhac_bayes", preset, 2, checkpoints=checkpoints)
    agent = make_agent("blrhac_thompson", preset, 2, params=AgentParams(bayes_precision=2.0), checkpoints=checkpoints)
    assert isinstance(agent, BayesAgent) and agent.thompson and agent.prior_precision == 2.0
    with pytest.raises(ValueError, match="adapt.bayes_precision"):
        AgentParams(bayes_precision=0.0)


def test_it_learns(transformer):
    accuracy = run_episodes(make_env(), BayesAgent(transformer, B, prior_precision=0.3), 6)
    assert sum(accuracy[-2:]) / 2 > sum(accuracy[:2]) / 2


@pytest.mark.parametrize("make", [lambda m: BLRHACAgent(m, 12), lambda m: BayesAgent(m, 12, prior_precision=0.5)])
def test_recording_changes_nothing_and_the_record_matches_the_accuracies(transformer, make):
    population = make_population(load_preset("small"), 0)
    protocol = Protocol("stationary", episodes=3, switch_after=1)
    plain = run_protocol(make(transformer), population, "test", protocol, seed=0, num_people=12)
    recorded = run_protocol(make(transformer), population, "test", protocol, seed=0, num_people=12, record=True)
    assert torch.equal(plain.accuracy, recorded.accuracy) and plain.confidence is None
    assert recorded.confidence.shape == (12, 4, 5) and bool(((recorded.confidence > 0) & (recorded.confidence <= 1)).all())
    assert torch.equal(recorded.correct.double().mean(-1), recorded.accuracy)
    assert bool((recorded.confidence[:, :, -1] > 0.999).all())  # the last object has one place left
