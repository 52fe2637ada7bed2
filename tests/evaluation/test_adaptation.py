"""The adaptation protocol: stationary vs nonstationary, the switch, CSV rows, the summary, bad input."""

import math

import pytest
import torch

from blrhac_rl import make_population
from blrhac_rl.agents import LinearAgent
from blrhac_rl.evaluation.adaptation import (
    ADAPTATION_COLUMNS,
    adaptation_rows,
    check_protocol,
    run_protocol,
    switch_partners,
    switch_summary,
)
from blrhac_rl.evaluation.stats import mean_ci
from blrhac_rl.report.figures import adaptation_figure
from blrhac_rl.report.tables import read_csv, write_csv


@pytest.fixture(scope="module")
def population():
    return make_population("small", 0)


def agent(people=100, lr=1.0):
    return LinearAgent("small", people, update="perceptron", lr=lr, seed=0)


def test_stationary_learning_and_the_switch(population):
    stationary = run_protocol(agent(), population, "test", "stationary", episodes=8, switch_after=4, seed=0)
    nonstationary = run_protocol(agent(), population, "test", "nonstationary", episodes=8, switch_after=4, seed=0)
    assert stationary.shape == (100, 8)
    # same people, same draws before the switch: identical first four episodes
    assert torch.equal(stationary[:, :4], nonstationary[:, :4])
    mean_s, mean_n = stationary.mean(0), nonstationary.mean(0)
    assert mean_s[3] > mean_s[0] + 0.2, "learning from corrections should raise accuracy"
    assert mean_n[4] < mean_s[4] - 0.2, "the unannounced switch should cost accuracy"
    assert mean_n[7] > mean_n[4], "and the agent should recover"


def test_switch_partners_are_other_people():
    for seed in range(5):
        partners = switch_partners(100, seed)
        assert (partners != torch.arange(100)).all() and sorted(partners.tolist()) == list(range(100))


def test_protocol_is_deterministic(population):
    a = run_protocol(agent(20), population, "test_far", "nonstationary", 6, 3, seed=1, num_people=20)
    b = run_protocol(agent(20), population, "test_far", "nonstationary", 6, 3, seed=1, num_people=20)
    assert torch.equal(a, b)


@pytest.mark.parametrize(
    "setting, episodes, switch, match",
    [("sometimes", 20, 10, "setting"), ("nonstationary", 20, 0, "switch_episode"),
     ("nonstationary", 20, 20, "switch_episode"), ("stationary", 1, 1, "episodes")],
)
def test_bad_protocol_input(setting, episodes, switch, match):
    with pytest.raises(ValueError, match=match):
        check_protocol(setting, episodes, switch)


def test_agent_batch_must_match_people(population):
    with pytest.raises(ValueError, match="batch_size"):
        run_protocol(agent(10), population, "test", "stationary", 4, 2)


def test_rows_summary_csv_and_figure(population, tmp_path):
    acc = torch.stack([run_protocol(agent(30), population, "test", s, 6, 3, seed=k, num_people=30)
                       for k, s in enumerate(["nonstationary"] * 3)])
    rows = adaptation_rows("small", "test", "nonstationary", "linear", acc)
    assert [r["episode"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert set(ADAPTATION_COLUMNS) <= set(rows[0])
    mean, low, high = mean_ci(acc[:, :, 0].reshape(-1))
    assert rows[0]["accuracy"] == pytest.approx(mean) and rows[0]["ci_low"] == pytest.approx(low)
    assert not math.isnan(rows[0]["seed_ci_low"]) and rows[0]["seeds"] == 3
    summary = switch_summary(rows, 3)
    assert summary[0]["drop"] == pytest.approx(rows[2]["accuracy"] - rows[3]["accuracy"])
    path = write_csv(tmp_path / "adaptation.csv", rows, ADAPTATION_COLUMNS)
    back = read_csv(path)
    assert list(back[0]) == list(ADAPTATION_COLUMNS) and len(back) == 6
    png = adaptation_figure(back, "nonstationary", tmp_path / "fig.png", switch_after=3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_mean_ci_matches_t_interval():
    values = torch.tensor([0.2, 0.4, 0.6, 0.8])
    mean, low, high = mean_ci(values)
    assert mean == pytest.approx(0.5)
    assert high - mean == pytest.approx(3.182 * values.std().item() / 2, rel=1e-4)
    assert mean_ci(torch.tensor([0.3], dtype=torch.float64)) == (0.3, 0.3, 0.3)
