"""run_episode is exactly the hand-written act -> step -> learn loop (oracle), with hooks in order."""

import torch
from tensordict import TensorDict

from blrhac_rl import keys, make_env, make_population
from blrhac_rl.agents import LinearAgent
from blrhac_rl.envs.runner import run_episode


def test_run_episode_equals_the_hand_written_loop():
    population = make_population("small", 0)
    theta = population["test"].theta[:6]
    results = []
    for use_runner in (True, False):
        env = make_env("small", batch_size=6, seed=3, split="test", population=population)
        agent = LinearAgent("small", 6, lr=1.0, seed=1)
        reset = TensorDict({keys.THETA: theta}, batch_size=[6])
        seen = []
        if use_runner:
            correct = run_episode(env, agent.act, reset, learn=agent.learn, on_step=lambda t, td: seen.append((t, td["action"].clone())))
        else:
            td, correct = env.reset(reset), torch.zeros(6, dtype=torch.float64)
            for t in range(env.preset.horizon):
                td = env.step(agent.act(td))
                agent.learn(td)
                seen.append((t, td["action"].clone()))
                correct += td["next", "reward"].squeeze(-1).double()
                td = td["next"]
        results.append((correct, seen, agent.theta_hat.clone()))
    (a, seen_a, theta_a), (b, seen_b, theta_b) = results
    assert torch.equal(a, b) and torch.equal(theta_a, theta_b)
    assert [t for t, _ in seen_a] == list(range(5)) and all(torch.equal(x, y) for (_, x), (_, y) in zip(seen_a, seen_b))
    assert a.dtype == torch.float64 and bool((a >= 0).all() and (a <= 5).all())
