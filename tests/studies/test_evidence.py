"""The evidence experiments the report cites: the Linear learning-rate sweep says whether any decision changed."""

from types import SimpleNamespace

from blrhac_rl.population import make_population
from blrhac_rl.presets import load_preset
from blrhac_rl.studies.config import AdaptParams
from blrhac_rl.studies.evidence import linear_alpha_rows

CPU = SimpleNamespace(torch_device="cpu")
SMALL = load_preset("small")


def test_the_perceptron_sweep_from_zeros_makes_the_same_decisions():
    params = AdaptParams(num_people=6, episodes=2, switch_episode=1)
    rows = linear_alpha_rows(CPU, SMALL, make_population(SMALL, 0), params, 0)
    assert [r["lr"] for r in rows] == [1.0, 5.0, 10.0]
    assert [r["same_decisions_as_first"] for r in rows] == [True, True, True]


def test_the_flag_compares_decisions_not_accuracies():
    """Seed 7, five people, the logistic rule at alpha 1 and 10: the same accuracy in every person's every episode
    (found by a search), but some wrong placements land on other locations, so the decisions are not the same."""
    params = AdaptParams(update="logistic", num_people=5, episodes=2, switch_episode=1, warmup_episodes=1)
    rows = linear_alpha_rows(CPU, SMALL, make_population(SMALL, 7), params, 7, alphas=(1.0, 10.0))
    assert rows[0]["accuracy"] == rows[1]["accuracy"]
    assert [r["same_decisions_as_first"] for r in rows] == [True, False]
