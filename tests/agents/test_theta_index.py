"""``theta_index="step"`` (issue 16, fact 12): the authors' stationary evaluator ``eval_online`` keeps one
theta_hat per step index of the episode, their ``pref_recon[i]``. The oracle: a step-indexed agent is one
person-indexed agent per step index, each shown only the decisions of its step."""

import pytest
import torch
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl import keys
from blrhac_rl.agents import BLRHACAgent, LinearAgent
from blrhac_rl.agents.methods import AgentParams

B = 16
EPISODES = 5


def make_env(seed=0):
    return blrhac_rl.make_env("small", batch_size=B, seed=seed, split="test", persist_preference=True)


def play(env, agent, episodes, on_decision):
    """Every decision of ``episodes`` episodes: ``on_decision(episode, step, acted, stepped)`` after ``learn``."""
    agent.begin()
    for episode in range(episodes):
        td = env.reset()
        for _ in range(env.preset.horizon):
            acted = agent.act(td)
            step = acted.get(keys.STEP_INDEX)
            assert bool((step == step[0]).all())  # the batched env's people are at the same step
            stepped = env.step(acted)
            agent.learn(stepped)
            on_decision(episode, int(step[0]), acted, stepped)
            td = step_mdp(stepped)
        agent.end_episode()


@pytest.mark.parametrize("update", ["perceptron", "logistic"])
def test_a_linear_theta_per_step_is_one_person_agent_per_step_index(update):
    agent = LinearAgent("small", B, update=update, lr=2.0, seed=0, theta_index="step")
    per_step = {}
    seen = []

    def check(episode, step, acted, stepped):
        oracle = per_step.setdefault(step, LinearAgent("small", B, update=update, lr=2.0, seed=0))
        assert torch.equal(acted.get(keys.THETA_HAT), oracle.estimate(acted)), (episode, step)
        oracle.learn(stepped)
        seen.append(step)

    play(make_env(), agent, EPISODES, check)
    assert sorted(set(seen)) == list(range(5)) and len(seen) == 5 * EPISODES
    estimates = torch.stack([per_step[s].theta_hat for s in range(5)], dim=1)
    assert torch.equal(agent.theta_hat, estimates)
    assert not torch.equal(estimates[:, 0], estimates[:, 1])  # the step indices learned apart


def test_blrhac_per_step_starts_each_step_at_psi_there_and_then_learns_it_alone(transformer):
    """init="last": step i's base is psi's output at the warm-up's decision of step i; Delta_i moves with the
    corrections of step i only (perceptron: a LinearAgent started at that base and shown them)."""
    agent = BLRHACAgent(transformer, B, update="perceptron", lr=2.0, seed=0, theta_index="step")
    psi_alone = BLRHACAgent(transformer, B, update="perceptron", lr=0.0, seed=0)  # the same history, no steps
    warm, oracles = {}, {}

    def check(episode, step, acted, stepped):
        if episode == 0:  # each step index once: its Delta is still zero when it acts
            assert torch.equal(acted.get(keys.THETA_HAT), psi_alone.estimate(acted)), step
            warm[step] = (acted.get(keys.THETA_HAT).clone(), stepped)
            psi_alone.learn(stepped)
            return
        if step not in oracles:  # the warm-up's correction of this step, then this step's own decisions
            base, warm_stepped = warm[step]
            oracles[step] = LinearAgent("small", B, update="perceptron", lr=2.0, init=base)
            oracles[step].learn(warm_stepped)
        oracle = oracles[step]
        assert torch.allclose(acted.get(keys.THETA_HAT), oracle.estimate(acted), atol=1e-6), (episode, step)
        oracle.learn(stepped)

    play(make_env(), agent, EPISODES, check)
    assert sorted(oracles) == list(range(5))
    assert not torch.equal(agent.base[:, 0], agent.base[:, 1])


def test_blrhac_authors_per_step_base_is_the_fine_tuned_psi_at_each_step(transformer):
    """init="authors": one warm-up episode holds one decision per step index, so their per-step means average to
    the one-theta_hat base, and the fine-tuned outputs differ between steps."""
    options = dict(update="perceptron", lr=1.0, seed=0, init="authors", psi_steps=5, psi_lr=1e-1)
    step = BLRHACAgent(transformer, B, theta_index="step", **options)
    person = BLRHACAgent(transformer, B, **options)
    for agent in (step, person):
        play(make_env(), agent, 1, lambda *args: None)
    assert step.base.shape == (B, 5, 5, 5) and person.base.shape == (B, 5, 5)
    torch.testing.assert_close(step.base.mean(1), person.base, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(step.base[:, 0], step.base[:, 4])


def test_theta_per_step_refuses_the_switching_warm_start_and_a_saved_state(transformer):
    with pytest.raises(ValueError, match="theta_index: init='authors_sum'"):
        BLRHACAgent(transformer, B, init="authors_sum", theta_index="step")
    with pytest.raises(ValueError, match="adapt.theta_index"):
        AgentParams(warm_start_init="authors_sum", theta_index="step")
    with pytest.raises(NotImplementedError, match="theta_index='person' only"):
        BLRHACAgent(transformer, B, theta_index="step").state_dict()
    with pytest.raises(ValueError, match="theta_index: expected one of"):
        LinearAgent("small", B, theta_index="object")
