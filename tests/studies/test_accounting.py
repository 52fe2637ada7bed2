"""compute.csv rows ask the agent what a decision and an update are (no branching on method names)."""

import math

from blrhac_rl import make_population
from blrhac_rl.agents import LinearAgent
from blrhac_rl.studies.accounting import COMPUTE_COLUMNS, compute_row


class EpisodeLearner(LinearAgent):
    """A toy method that adapts only between episodes: its update is end_episode, as the agent itself says."""

    heavy_update = True
    calls = 0

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.update_rule = None  # no per-correction rule to count analytically

    def cost_calls(self, observation, stepped):
        return {**super().cost_calls(observation, stepped), "update": self.count}

    def count(self):
        EpisodeLearner.calls += 1


def test_rows_for_an_online_rule_and_for_an_agent_that_declares_its_own_update():
    population = make_population("small", 0)
    row = compute_row("linear", population, lambda b: LinearAgent("small", b, lr=1.0), seed=0, repeats=20)
    assert set(COMPUTE_COLUMNS) <= set(row) and row["method"] == "linear" and row["env"] == "small"
    assert row["flops_update"] == 0 and row["flops_update_analytic"] == 2 and row["flops_update_dense"] == 50
    assert 0 < row["latency_update_us"] <= row["latency_update_p99_us"]
    other = compute_row("episode_learner", population, lambda b: EpisodeLearner("small", b, lr=1.0), seed=0, repeats=20)
    assert math.isnan(other["flops_update_analytic"]) and math.isnan(other["flops_update_dense"])
    # heavy updates are timed max(3, repeats // 10) times after 1 warm-up, plus once by the FLOP counter
    assert EpisodeLearner.calls == 1 + 1 + 3
