"""OnlineTransformerAgent: acts with psi(history), fine-tunes one model per person between episodes."""

import copy

import pytest
import torch
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl import keys
from blrhac_rl.agents import OnlineTransformerAgent
from blrhac_rl.data.live import LiveHistory
from blrhac_rl.evaluation.compute import count_flops
from blrhac_rl.modules.model import ModelConfig, make_model

B = 4


def make_env(batch_size=B, seed=0):
    return blrhac_rl.make_env("small", batch_size=batch_size, seed=seed, split="test", persist_preference=True)


def play_episode(env, agent):
    """One episode; returns the stepped tensordicts and the episode's accuracy."""
    td, stepped, rewards = env.reset(), [], []
    for _ in range(env.preset.horizon):
        td = env.step(agent.act(td))
        agent.learn(td)
        stepped.append(td.clone())
        rewards.append(td["next", "reward"])
        td = step_mdp(td)
    return stepped, torch.cat(rewards, -1).mean().item()


def test_runs_end_to_end_and_fine_tunes_between_episodes(transformer):
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, lr=1e-2, sgd_steps=5)
    agent.begin()
    pretrained = {k: v.clone() for k, v in agent.params.items()}
    for episode in range(2):
        frozen = {k: v.detach().clone() for k, v in agent.params.items()}
        _, accuracy = play_episode(env, agent)
        assert 0.0 <= accuracy <= 1.0
        for k, v in agent.params.items():  # no learning during the episode
            assert torch.equal(v, frozen[k]), k
        agent.end_episode()
        assert agent.data.batch_size == (B, (episode + 1) * env.preset.horizon)
        assert agent.last_loss.shape == (B,) and bool(torch.isfinite(agent.last_loss).all())
    moved = [k for k, v in agent.params.items() if not torch.equal(v, pretrained[k])]
    assert len(moved) == len(pretrained)  # SGD on ALL the model's parameters (every one gets a gradient here)
    for i in range(B):
        assert any(not torch.equal(v[i], pretrained[k][i]) for k, v in agent.params.items())


def test_acts_with_psi_on_the_history_before_fine_tuning(transformer):
    env = make_env()
    agent = OnlineTransformerAgent(transformer, B, sgd_steps=0)
    mirror = LiveHistory(B, transformer.config.history, 5, 5)
    agent.begin()
    for _ in range(2):
        td = env.reset()
        for _ in range(env.preset.horizon):
            expected = transformer(mirror.window(td))["theta_hat"]
            td = agent.act(td)
            torch.testing.assert_close(td["theta_hat"], expected, rtol=1e-5, atol=1e-5)
            td = env.step(td)
            agent.learn(td)
            mirror.record(td, td["next", "correction"])
            td = step_mdp(td)
        agent.end_episode()
        mirror.new_episode()


def test_fine_tuning_is_plain_sgd_on_a_per_person_copy(transformer):
    """The vectorised update equals torch.optim.SGD on a deep copy of the model, person by person."""
    env = make_env()
    lr, steps = 5e-2, 3
    agent = OnlineTransformerAgent(transformer, B, lr=lr, sgd_steps=steps)
    agent.begin()
    for _ in range(2):
        play_episode(env, agent)
        before = [agent.person_state(i) for i in range(B)]
        agent.end_episode()
    data = agent.data
    for i in range(B):
        model = copy.deepcopy(transformer).eval()
        model.load_state_dict(before[i])
        model.requires_grad_(True)
        opt = torch.optim.SGD(model.parameters(), lr=lr)
        person = data[i]
        for _ in range(steps):
            logits, _ = model.module(*(person.get(k) for k in model.in_keys))
            loss = torch.nn.functional.cross_entropy(logits, person.get(keys.CORRECTION))
            opt.zero_grad()
            loss.backward()
            opt.step()
        after = agent.person_state(i)
        for k, v in model.state_dict().items():
            torch.testing.assert_close(after[k], v, rtol=1e-4, atol=1e-6, msg=f"person {i}, {k}")


def test_people_are_independent(transformer):
    """Changing person j's data changes nobody else's fine-tuned weights."""
    j = 1
    env, other_env = make_env(seed=0), make_env(seed=7)
    a = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    driver = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    b = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=2)
    for agent in (a, driver, b):
        agent.begin()
    for _ in range(2):
        own, _ = play_episode(env, a)
        other, _ = play_episode(other_env, driver)
        for td, td_other in zip(own, other):
            mixed = td.clone()
            mixed[j] = td_other[j]
            b.act(mixed)
            b.learn(mixed)
        a.end_episode()
        driver.end_episode()
        b.end_episode()
    assert not torch.equal(a.data[j].get(keys.CORRECTION), b.data[j].get(keys.CORRECTION)) or not torch.equal(
        a.data[j].get(keys.OBJECT), b.data[j].get(keys.OBJECT)
    )
    for k in a.params:
        for i in range(B):
            if i != j:
                assert torch.equal(a.params[k][i], b.params[k][i]), (k, i)
    assert any(not torch.equal(a.params[k][j], b.params[k][j]) for k in a.params)


def test_new_person_restores_the_pretrained_weights_of_the_masked_rows(transformer):
    agent = OnlineTransformerAgent(transformer, B, lr=5e-2, sgd_steps=1)
    agent.begin()
    play_episode(make_env(), agent)
    agent.end_episode()
    tuned = {k: v.detach().clone() for k, v in agent.params.items()}
    mask = torch.tensor([True, False, True, False])
    agent.new_person(mask)
    for k, v in agent.params.items():
        assert torch.equal(v[mask], agent.pretrained[k].expand_as(v[mask])), k
        assert torch.equal(v[~mask], tuned[k][~mask]), k
    assert not agent.data.get("weight")[mask].any() and agent.data.get("weight")[~mask].all()
    assert not agent.history.steps[keys.VALID][mask].any()
    # a forgotten person has no data: the next update leaves them at the pretrained weights
    agent.end_episode()
    for k, v in agent.params.items():
        assert torch.equal(v[mask], agent.pretrained[k].expand_as(v[mask])), k
    agent.begin()
    assert agent.data is None
    for k, v in agent.params.items():
        assert torch.equal(v, agent.pretrained[k].expand_as(v)), k


def test_zero_lr_or_steps_keep_the_weights_and_the_callers_model_is_untouched(transformer):
    original = {k: v.clone() for k, v in transformer.state_dict().items()}
    for kwargs in ({"lr": 0.0}, {"sgd_steps": 0}):
        agent = OnlineTransformerAgent(transformer, B, **kwargs)
        agent.begin()
        play_episode(make_env(), agent)
        agent.end_episode()
        for k, v in agent.params.items():
            assert torch.equal(v, agent.pretrained[k].expand_as(v)), k
    for k, v in transformer.state_dict().items():
        assert torch.equal(v, original[k]), k
    assert not transformer.training


def test_bad_arguments(transformer):
    cfg = ModelConfig(backbone="transformer", head="no_prior", history=4, d_model=8, num_layers=1)
    model = make_model("small", cfg)
    with pytest.raises(ValueError, match="head='prior'"):
        OnlineTransformerAgent(model, B)
    with pytest.raises(ValueError, match="sgd_steps"):
        OnlineTransformerAgent(transformer, B, sgd_steps=-1)
    with pytest.raises(ValueError, match="lr"):
        OnlineTransformerAgent(transformer, B, lr=float("nan"))
    agent = OnlineTransformerAgent(transformer, B)
    td = make_env().reset()
    td["action"] = torch.zeros(B, dtype=torch.long)
    with pytest.raises(KeyError, match="correction"):
        agent.learn(td)


def test_flop_counter_sees_the_decision_and_the_update(transformer):
    """The compute accounting counts FLOPs of act and end_episode under FlopCounterMode (batch 1)."""
    env = make_env(batch_size=1)
    agent = OnlineTransformerAgent(transformer, 1, lr=1e-2, sgd_steps=2)
    agent.begin()
    play_episode(env, agent)
    agent.end_episode()
    obs = env.reset()
    decision = count_flops(lambda: agent.act(obs.clone()))
    update = count_flops(agent.end_episode)
    assert decision > 0 and update > decision
