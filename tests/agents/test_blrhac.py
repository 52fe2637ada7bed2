"""BLRHACAgent on the real batched env with a tiny pretrained transformer/prior psi."""

import pytest
import torch
from torchrl.envs.utils import step_mdp

import blrhac_rl
from blrhac_rl import keys
from blrhac_rl.agents import BLRHACAgent
from blrhac_rl.data.live import LiveHistory
from blrhac_rl.modules.model import ModelConfig, make_model
from paper_rules import logistic_update, perceptron_update

B = 16


def make_env(batch_size=B, seed=0):
    return blrhac_rl.make_env("small", batch_size=batch_size, seed=seed, split="test", persist_preference=True)


def run_episodes(env, agent, episodes, on_step=None):
    """Per-episode accuracy; ``on_step(td)`` sees every tensordict right after ``agent.act``."""
    accuracy = []
    agent.begin()
    for _ in range(episodes):
        td = env.reset()
        rewards = []
        for _ in range(env.preset.horizon):
            td = agent.act(td)
            if on_step is not None:
                on_step(td)
            td = env.step(td)
            agent.learn(td)
            rewards.append(td["next", "reward"])
            td = step_mdp(td)
        agent.end_episode()
        accuracy.append(torch.cat(rewards, -1).mean().item())
    return accuracy


def test_refuses_a_model_without_the_prior_head():
    cfg = ModelConfig(backbone="transformer", head="no_prior", history=4, d_model=8, num_layers=1)
    model = make_model("small", cfg)
    with pytest.raises(ValueError, match="head='prior'.*got head='no_prior'"):
        BLRHACAgent(model, B)
    with pytest.raises(TypeError, match="PreferenceModel"):
        BLRHACAgent(torch.nn.Linear(2, 2), B)


def test_refuses_an_unknown_schedule(transformer):
    with pytest.raises(ValueError, match="schedule.*warm_start.*once.*every_step"):
        BLRHACAgent(transformer, B, schedule="sometimes")
    with pytest.raises(ValueError, match="lr"):
        BLRHACAgent(transformer, B, lr=-1.0)


def test_once_with_zero_lr_keeps_psis_first_estimate_exactly(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=0.0, schedule="once")
    seen, prior_now = [], []

    def on_step(td):
        seen.append(td["theta_hat"].clone())
        prior_now.append(agent.prior(td))

    run_episodes(env, agent, 2, on_step)
    assert len(seen) == 2 * env.preset.horizon
    for theta in seen[1:]:
        assert torch.equal(theta, seen[0])
    # ... and that first estimate is psi's output, while psi(history) itself moved on as the history grew
    assert torch.equal(seen[0], prior_now[0])
    assert not torch.equal(prior_now[-1], prior_now[0])


def test_once_first_estimate_is_psi_on_the_empty_history(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=0.0, schedule="once")
    agent.begin()
    td = env.reset()
    expected = transformer(LiveHistory(B, transformer.config.history, 5, 5).window(td))["theta_hat"]
    td = agent.act(td)
    assert torch.equal(td["theta_hat"], expected)


def test_every_step_with_zero_lr_is_psi_on_the_history_at_every_step(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=0.0, schedule="every_step")
    mirror = LiveHistory(B, transformer.config.history, 5, 5)  # the test's own record of the interaction
    agent.begin()
    thetas = []
    for episode in range(2):
        td = env.reset()
        for _ in range(env.preset.horizon):
            expected = transformer(mirror.window(td))["theta_hat"]
            td = agent.act(td)
            assert torch.equal(td["theta_hat"], expected)
            thetas.append(expected)
            td = env.step(td)
            agent.learn(td)
            mirror.record(td, td["next", "correction"])
            td = step_mdp(td)
        agent.end_episode()
        mirror.new_episode()
    assert torch.equal(agent.delta, torch.zeros_like(agent.delta))
    assert not torch.equal(thetas[0], thetas[-1])  # the estimate does follow the history


def test_one_perceptron_step_moves_delta_by_the_closed_form(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, update="perceptron", lr=0.7)
    agent.begin()
    td = env.reset()
    for _ in range(3):
        before = agent.delta.clone()
        td = agent.act(td)
        td = env.step(td)
        agent.learn(td)
        expected = perceptron_update(before, td["object"], td["action"], td["next", "correction"], 0.7)
        assert torch.equal(agent.delta, expected)
        td = step_mdp(td)
    assert agent.delta.abs().sum() > 0


def test_logistic_step_is_the_closed_form_at_the_acted_estimate(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, update="logistic", lr=0.5)
    agent.begin()
    td = agent.act(env.reset())
    before = agent.delta.clone()
    td = env.step(td)
    agent.learn(td)
    theta = td["theta_hat"]
    step = theta - logistic_update(theta, td["object"], td["action_mask"], td["next", "correction"], 0.5)
    torch.testing.assert_close(agent.delta, before - step)


def test_once_updates_theta_hat_by_the_closed_form(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=1.0, schedule="once")
    agent.begin()
    td = agent.act(env.reset())
    before = td["theta_hat"].clone()
    td = env.step(td)
    agent.learn(td)
    expected = perceptron_update(before, td["object"], td["action"], td["next", "correction"], 1.0)
    assert torch.equal(agent.act(step_mdp(td))["theta_hat"], expected)


def test_psi_is_frozen_and_the_callers_model_untouched(transformer):
    original = {k: v.clone() for k, v in transformer.state_dict().items()}
    grads = [p.requires_grad for p in transformer.parameters()]
    agent = BLRHACAgent(transformer, B, lr=1.0)
    assert not agent.psi.training
    assert not any(p.requires_grad for p in agent.psi.parameters())
    psi_before = {k: v.clone() for k, v in agent.psi.state_dict().items()}
    run_episodes(make_env(), agent, 3)
    for k, v in agent.psi.state_dict().items():
        assert torch.equal(v, psi_before[k]), k
        assert torch.equal(v, original[k]), k
    for k, v in transformer.state_dict().items():
        assert torch.equal(v, original[k]), k
    assert [p.requires_grad for p in transformer.parameters()] == grads


def test_new_person_forgets_only_the_masked_rows(transformer):
    agent = BLRHACAgent(transformer, B, lr=1.0)
    run_episodes(make_env(), agent, 2)
    delta, valid = agent.delta.clone(), agent.history.steps[keys.VALID].clone()
    assert valid.all() and (delta.flatten(1).abs().sum(1) > 0).any()
    mask = torch.zeros(B, dtype=torch.bool)
    mask[[0, 3]] = True
    agent.new_person(mask)
    assert torch.equal(agent.delta[mask], torch.zeros_like(delta[mask]))
    assert torch.equal(agent.delta[~mask], delta[~mask])
    assert not agent.history.steps[keys.VALID][mask].any()
    assert agent.history.steps[keys.VALID][~mask].all()
    with pytest.raises(ValueError, match="mask"):
        agent.new_person(torch.ones(B + 1, dtype=torch.bool))


def test_end_episode_keeps_the_history_across_episodes(transformer):
    agent = BLRHACAgent(transformer, B)
    run_episodes(make_env(), agent, 1)
    assert int(agent.history.episode[0]) == 1
    assert agent.history.steps[keys.VALID].sum(1).tolist() == [5] * B  # one episode of N = 5 steps, K - 1 = 9


def test_learn_needs_the_stepped_tensordict(transformer):
    agent = BLRHACAgent(transformer, B)
    agent.begin()
    td = agent.act(make_env().reset())
    with pytest.raises(KeyError, match="correction"):
        agent.learn(td)


def test_every_step_improves_over_episodes(transformer):
    agent = BLRHACAgent(transformer, 64, update="perceptron", lr=1.0, schedule="every_step")
    accuracy = run_episodes(make_env(batch_size=64), agent, 8)
    late = sum(accuracy[4:]) / 4
    assert late > accuracy[0] + 0.15, accuracy


def count_psi_calls(agent):
    """A forward hook on the agent's psi: every call and its output (counted by PyTorch, not by the agent)."""
    calls = []
    agent.psi.register_forward_hook(lambda module, args, out: calls.append(out.get("theta_hat").clone()))
    return calls


def test_warm_start_runs_psi_only_during_the_warm_up_episode(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=0.0)  # the default schedule is the paper's warm start
    assert agent.schedule == "warm_start"
    calls = count_psi_calls(agent)
    seen = []
    run_episodes(env, agent, 4, lambda td: seen.append(td["theta_hat"].clone()))
    n = env.preset.horizon
    assert len(calls) == n, "psi runs at every decision of the warm-up episode and never after"
    assert agent.psi_calls == n and agent.decisions == 4 * n
    for theta, psi_out in zip(seen[:n], calls):
        assert torch.equal(theta, psi_out)  # during the warm-up: psi(history_t) (+ Delta, zero here)
    for theta in seen[n:]:
        assert torch.equal(theta, calls[-1])  # after it: psi's last output, frozen


def test_warm_start_adds_the_online_steps_to_psis_last_output(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, update="perceptron", lr=1.0)
    calls = count_psi_calls(agent)
    agent.begin()
    run_episodes(env, agent, 1)
    agent_delta = agent.delta.clone()
    assert agent_delta.abs().sum() > 0
    td = agent.act(env.reset())
    assert torch.equal(td["theta_hat"], calls[-1] + agent_delta)
    td = env.step(td)
    agent.learn(td)
    expected = perceptron_update(td["theta_hat"], td["object"], td["action"], td["next", "correction"], 1.0)
    assert torch.equal(agent.act(step_mdp(td))["theta_hat"], expected)
    assert len(calls) == env.preset.horizon


def test_warm_start_new_person_runs_psi_again_for_that_row_only(transformer):
    env = make_env()
    agent = BLRHACAgent(transformer, B, lr=1.0)
    run_episodes(env, agent, 2)
    assert not agent.live.any()
    mask = torch.zeros(B, dtype=torch.bool)
    mask[2] = True
    agent.new_person(mask)
    assert torch.equal(agent.live, mask) and agent.delta[2].abs().sum() == 0
    calls = count_psi_calls(agent)
    episodes = []
    for _ in range(2):
        seen = []
        td = env.reset()
        for _ in range(env.preset.horizon):
            td = agent.act(td)
            seen.append(td["theta_hat"].clone())
            td = env.step(td)
            agent.learn(td)
            td = step_mdp(td)
        agent.end_episode()
        episodes.append(seen)
    assert len(calls) == env.preset.horizon  # the new person's warm-up only
    assert not agent.live.any()


def test_authors_warm_start_with_no_sgd_is_the_mean_psi_output_plus_the_steps(transformer):
    """init="authors", psi_steps=0: base = mean over the warm-up decisions of psi's outputs, Delta added after."""
    env = make_env()
    agent = BLRHACAgent(transformer, B, update="perceptron", lr=1.0, init="authors", psi_steps=0)
    calls = count_psi_calls(agent)
    seen = []
    run_episodes(env, agent, 1, lambda td: seen.append(td["theta_hat"].clone()))
    for theta, psi_out in zip(seen, calls):
        assert torch.equal(theta, psi_out)  # the authors act with psi alone during the warm-up
    expected = torch.stack(calls).mean(0) + agent.delta
    td = agent.act(env.reset())
    torch.testing.assert_close(td["theta_hat"], expected)
    assert len(calls) == env.preset.horizon


def test_authors_warm_start_fine_tunes_a_copy_of_psi(transformer):
    env = make_env()
    plain = BLRHACAgent(transformer, B, lr=0.0, init="authors", psi_steps=0)
    tuned = BLRHACAgent(transformer, B, lr=0.0, init="authors", psi_steps=5, psi_lr=1e-1)
    before = {k: v.clone() for k, v in tuned.psi.state_dict().items()}
    run_episodes(env, plain, 1)
    run_episodes(make_env(), tuned, 1)
    assert not torch.allclose(plain.base, tuned.base)  # the 5 SGD steps moved the estimate
    for k, v in tuned.psi.state_dict().items():
        assert torch.equal(v, before[k]), k  # on a copy: psi itself stays frozen


def test_authors_sum_warm_start_is_their_switching_evaluators_sum_over_one_less_and_no_step(transformer):
    """init="authors_sum" (issue 16, fact 3): psi alone during the warm-up, no online step there, then
    base = the sum of psi's outputs over the decisions with a choice divided by their number minus one."""
    env = make_env()
    agent = BLRHACAgent(transformer, B, update="perceptron", lr=1.0, init="authors_sum")
    calls = count_psi_calls(agent)
    seen, choices = [], []

    def record(td):
        seen.append(td["theta_hat"].clone())
        choices.append(td[keys.ACTION_MASK].sum(-1) >= 2)

    deltas = []
    agent.end_episode = (lambda end: lambda: (deltas.append(agent.delta.clone()), end()))(agent.end_episode)
    run_episodes(env, agent, 2, record)
    n = env.preset.horizon
    assert len(calls) == n, "psi ran after the warm-up"
    for theta, psi_out in zip(seen[:n], calls):
        assert torch.equal(theta, psi_out)
    assert not deltas[0].any(), "an online step was applied during the warm-up"
    counted = torch.stack(choices[:n], 1).float()  # (B, N): small has one forced last decision per episode
    assert (counted.sum(1) == n - 1).all()
    total = sum(c.view(-1, 1, 1) * out for c, out in zip(counted.unbind(1), calls))
    torch.testing.assert_close(agent.base, total / (n - 2))
    assert deltas[1].any(), "no online step after the warm-up"
    torch.testing.assert_close(seen[n], agent.base)  # the first decision after the warm-up: base + no step yet
