"""LinearAgent on the real batched env: learning from corrections, random ties, frozen learner, bad inputs."""

import pytest
import torch
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl.agents import Agent, LinearAgent
from paper_rules import perceptron_update

B = 64


def make_env(seed=0):
    return blrhac_rl.make_env("small", batch_size=B, seed=seed, split="test", persist_preference=True)


def run_episodes(env, agent, episodes):
    """Per-episode accuracy (share of placements the person did not have to correct)."""
    accuracy = []
    for _ in range(episodes):
        td = env.reset()
        rewards = []
        for _ in range(env.preset.horizon):
            td = agent.act(td)
            td = env.step(td)
            agent.learn(td)
            rewards.append(td["next", "reward"])
            td = step_mdp(td)
        agent.end_episode()
        accuracy.append(torch.cat(rewards, -1).mean().item())
    return accuracy


@pytest.mark.parametrize("update", ["perceptron", "logistic"])
def test_learns_the_person_from_corrections(update):
    env = make_env()
    agent = LinearAgent("small", B, update=update, lr=1.0, seed=0)
    accuracy = run_episodes(env, agent, 10)
    late = sum(accuracy[5:]) / 5
    assert late > accuracy[0] + 0.2, accuracy


def test_zeros_init_breaks_ties_at_random():
    env = make_env()
    td = LinearAgent("small", B, seed=0).act(env.reset())
    first = td["action"]
    assert len(first.unique()) >= 3
    assert bool(td["action_mask"][torch.arange(B), first].all())
    again = LinearAgent("small", B, seed=0).act(env.reset())["action"]
    other = LinearAgent("small", B, seed=1).act(env.reset())["action"]
    assert torch.equal(first, again)
    assert not torch.equal(first, other)


def test_act_writes_the_estimate_and_learn_applies_the_paper_rule():
    env = make_env()
    agent = LinearAgent("small", B, update="perceptron", lr=0.5, seed=0)
    td = env.reset()
    for _ in range(2):
        td = agent.act(td)
        assert torch.equal(td["theta_hat"], agent.theta_hat)
        assert td["logits"].shape == (B, 5)
        before = agent.theta_hat
        td = env.step(td)
        metrics = agent.learn(td)
        expected = perceptron_update(before, td["object"], td["action"], td["next", "correction"], 0.5)
        assert torch.equal(agent.theta_hat, expected)
        assert metrics["accuracy"].item() == pytest.approx(td["next", "reward"].mean().item())
        assert torch.equal(td["theta_hat"], before)
        td = step_mdp(td)


def test_zero_learning_rate_keeps_theta_hat_exactly():
    init = torch.randn(5, 5, generator=torch.Generator().manual_seed(0))
    for update in ["perceptron", "logistic"]:
        agent = LinearAgent("small", B, update=update, lr=0.0, init=init)
        run_episodes(make_env(), agent, 2)
        assert torch.equal(agent.theta_hat, init.expand(B, 5, 5))


def test_given_init_is_acted_on():
    init = torch.randn(B, 5, 5, generator=torch.Generator().manual_seed(1))
    env = make_env()
    td = LinearAgent((5, 5), B, init=init).act(env.reset())
    rows = torch.arange(B)
    best = init[rows, td["object"]].masked_fill(~td["action_mask"], -torch.inf).argmax(-1)
    assert torch.equal(td["action"], best)


def test_new_person_resets_only_the_masked_rows():
    agent = LinearAgent("small", B, lr=1.0)
    run_episodes(make_env(), agent, 1)
    learned = agent.theta_hat.clone()
    assert (learned != 0).flatten(1).any(1).all()
    mask = torch.zeros(B, dtype=torch.bool)
    mask[:10] = True
    agent.new_person(mask)
    assert torch.equal(agent.theta_hat[:10], torch.zeros(10, 5, 5))
    assert torch.equal(agent.theta_hat[10:], learned[10:])
    agent.begin()
    assert torch.equal(agent.theta_hat, torch.zeros(B, 5, 5))
    with pytest.raises(ValueError, match="mask"):
        agent.new_person(torch.ones(B + 1, dtype=torch.bool))


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="lr"):
        LinearAgent("small", B, lr=-1.0)
    with pytest.raises(ValueError, match="perceptron.*logistic"):
        LinearAgent("small", B, update="sgd")
    with pytest.raises(ValueError, match=r"init: expected shape \(5, 5\) or \(64, 5, 5\)"):
        LinearAgent("small", B, init=torch.zeros(4, 5))
    with pytest.raises(ValueError, match="init"):
        LinearAgent("small", B, init="population")
    with pytest.raises(ValueError, match="init"):
        LinearAgent("small", B, init=torch.full((5, 5), float("nan")))
    with pytest.raises(ValueError, match="batch_size"):
        LinearAgent("small", 0)
    with pytest.raises(ValueError, match="preset"):
        LinearAgent((5,), B)
    agent = LinearAgent("small", 8)
    with pytest.raises(ValueError, match="batch size"):
        agent.act(make_env().reset())


def test_base_agent_does_not_learn():
    agent = Agent(5, 5, B)
    with pytest.raises(NotImplementedError):
        agent.act(make_env().reset())
    assert len(agent.learn(make_env().reset()).keys()) == 0
