"""The authors' fine-tuning loss (issue 16, fact 13): ``nn.CrossEntropyLoss(reduction='sum')`` on the placed object's
theta row, unmasked over the L locations, after ``model.train()`` (``evaluators.py``'s ``loss_fn[1]``)."""

import copy

import pytest
import torch
from torch import nn
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl import keys
from blrhac_rl.agents import BLRHACAgent, OnlineTransformerAgent
from blrhac_rl.agents.per_person import PersonModels

B = 4


def make_env(batch_size=B, seed=0):
    return blrhac_rl.make_env("small", batch_size=batch_size, seed=seed, split="test", persist_preference=True)


def play_episode(env, agent):
    td = env.reset()
    for _ in range(env.preset.horizon):
        td = env.step(agent.act(td))
        agent.learn(td)
        td = step_mdp(td)


def without_dropout(model):
    """``model`` with every dropout at p = 0, so train mode changes nothing an oracle cannot reproduce."""
    model = copy.deepcopy(model)
    for module in model.modules():
        if isinstance(module, nn.Dropout):
            module.p = 0.0
    return model


def dropouts(model) -> list[float]:
    return [m.p for m in model.modules() if isinstance(m, nn.Dropout) and m.p > 0]


def their_sgd(model, state, person, lr, steps):
    """The oracle, as their evaluator spells it: ``model.train()``, then per step ``torch.optim.SGD`` on
    ``CrossEntropyLoss(reduction='sum')`` of theta_hat's row at the placed object against the correction, over
    every decision and every location."""
    model = copy.deepcopy(model)
    model.load_state_dict(state)
    model.requires_grad_(True)
    model.train()
    opt = torch.optim.SGD(model.parameters(), lr=lr)
    loss_fn = nn.CrossEntropyLoss(reduction="sum")
    obj = person.get(keys.OBJECT)
    for _ in range(steps):
        _, theta = model.module(*(person.get(k) for k in model.in_keys))
        loss = loss_fn(theta[torch.arange(len(obj)), obj], person.get(keys.CORRECTION))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return model.state_dict()


def fine_tuned(model, batch_size, loss, seed=0, lr=1e-2, steps=3, episodes=2):
    """An Online Transformer agent after ``episodes`` episodes, the weights before its last update, and itself."""
    env = make_env(batch_size)
    agent = OnlineTransformerAgent(model, batch_size, lr=lr, sgd_steps=steps, seed=seed, loss=loss)
    agent.begin()
    for _ in range(episodes):
        play_episode(env, agent)
        before = [agent.person_state(i) for i in range(batch_size)]
        agent.end_episode()
    return agent, before


@pytest.mark.parametrize("batch_size", [B, 1])
def test_the_authors_loss_is_their_sum_cross_entropy_over_every_location(transformer, batch_size):
    """Without dropout, the vectorised (and the one-person) update under ``authors_sum`` equals torch.optim.SGD on
    their summed, unmasked cross-entropy, person by person; it is not our masked mean's update."""
    model = without_dropout(transformer)
    lr, steps = 1e-2, 3
    agent, before = fine_tuned(model, batch_size, "authors_sum", lr=lr, steps=steps)
    ours, _ = fine_tuned(model, batch_size, "bc_mean", lr=lr, steps=steps)
    occupied = ~agent.data.get(keys.ACTION_MASK)
    assert bool(occupied.any()), "no decision saw an occupied location: the mask would not matter"
    for i in range(batch_size):
        expected = their_sgd(model, before[i], agent.data[i], lr, steps)
        after = agent.person_state(i)
        for name, value in expected.items():
            torch.testing.assert_close(after[name], value, rtol=1e-4, atol=1e-6, msg=f"person {i}, {name}")
        assert any(not torch.allclose(ours.person_state(i)[name], value) for name, value in after.items())
    assert agent.models.model.training is False  # back in eval mode to act


def test_the_authors_loss_runs_dropout_from_the_agents_own_stream(transformer):
    """With psi's dropout (head_dropout 0.25) train mode matters: the update differs from the dropout-free one, it
    is the same for the same seed and another for another seed, and the tie stream is not drawn from."""
    assert dropouts(transformer), "the tiny transformer has no dropout to switch on"
    agent, before = fine_tuned(transformer, B, "authors_sum", seed=3)
    again, _ = fine_tuned(transformer, B, "authors_sum", seed=3)
    other, _ = fine_tuned(transformer, B, "authors_sum", seed=4)
    ours, _ = fine_tuned(transformer, B, "bc_mean", seed=3)
    for name, value in agent.params.items(include_nested=True, leaves_only=True):
        assert torch.equal(again.params.get(name), value), name
    assert any(not torch.equal(other.params.get(name), value)
               for name, value in agent.params.items(include_nested=True, leaves_only=True))
    expected = their_sgd(without_dropout(transformer), before[0], agent.data[0], 1e-2, 3)
    after = agent.person_state(0)
    assert any(not torch.allclose(after[name], value, rtol=1e-4, atol=1e-6) for name, value in expected.items())
    assert torch.equal(agent.generator.get_state(), ours.generator.get_state())


def test_fine_tune_refuses_an_unknown_loss_and_the_authors_loss_without_a_dropout_stream(transformer):
    models = PersonModels(transformer, 2)
    data = fine_tuned(transformer, 2, "bc_mean", episodes=1)[0].data
    with pytest.raises(ValueError, match="loss: expected one of"):
        models.fine_tune(data, 1, 1e-2, loss="sum")
    with pytest.raises(ValueError, match="dropout_generator"):
        models.fine_tune(data, 1, 1e-2, loss="authors_sum")
    with pytest.raises(ValueError, match="loss"):
        OnlineTransformerAgent(transformer, 2, loss="authors")


def test_the_authors_warm_start_fine_tunes_psi_with_the_authors_loss(transformer):
    """BLR-HAC's init="authors" with psi_loss="authors_sum": base is the mean output, over the warm-up's decisions,
    of psi fine-tuned by their loss (the oracle above, on each person's warm-up)."""
    model = without_dropout(transformer)
    env = make_env()
    agent = BLRHACAgent(model, B, lr=0.0, init="authors", psi_steps=3, psi_lr=1e-2, psi_loss="authors_sum")
    ours = BLRHACAgent(model, B, lr=0.0, init="authors", psi_steps=3, psi_lr=1e-2)
    probe = OnlineTransformerAgent(model, B, lr=0.0)  # stores the warm-up's windows as the warm start does
    for a in (agent, ours, probe):
        a.begin()
    td = env.reset()
    for _ in range(env.preset.horizon):
        acted = agent.act(td.clone())
        ours.act(td.clone())
        probe.act(td.clone())
        td = env.step(acted)
        for a in (agent, ours, probe):
            a.learn(td)
        td = step_mdp(td)
    for a in (agent, ours, probe):
        a.end_episode()
    data = probe.data
    for i in range(B):
        tuned = copy.deepcopy(model)
        tuned.load_state_dict(their_sgd(model, model.state_dict(), data[i], 1e-2, 3))
        tuned.eval()
        with torch.no_grad():
            _, theta = tuned.module(*(data[i].get(k) for k in model.in_keys))
        torch.testing.assert_close(agent.base[i], theta.mean(0), rtol=1e-4, atol=1e-5)
    assert not torch.allclose(agent.base, ours.base)
