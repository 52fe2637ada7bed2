"""The adaptation protocol: warm-up, stationary vs nonstationary, the switch's partners, both accuracies, CSV
rows with per-person seed averaging, the summary, bad input, and that agents never see the hidden preference."""

import math

import pytest
import torch

from blrhac_rl import keys, make_population
from blrhac_rl.agents import LinearAgent, OnlineTransformerAgent
from blrhac_rl.evaluation.adaptation import (
    ADAPTATION_COLUMNS,
    Protocol,
    ProtocolResult,
    adaptation_rows,
    check_protocol,
    person_blocks,
    random_derangement,
    run_protocol,
    switch_partners,
    switch_summary,
)
from blrhac_rl.evaluation.stats import mean_ci
from blrhac_rl.seeding import derive_seed
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.report.figures import adaptation_figure, adaptation_figures
from blrhac_rl.report.tables import read_csv, write_csv


@pytest.fixture(scope="module")
def population():
    return make_population("small", 0)


def agent(people=100, lr=1.0):
    return LinearAgent("small", people, update="perceptron", lr=lr, seed=0)


def test_stationary_learning_and_the_switch(population):
    stationary = run_protocol(agent(), population, "test", Protocol("stationary", 8, 4, warmup_episodes=0), seed=0)
    nonstationary = run_protocol(agent(), population, "test", Protocol("nonstationary", 8, 4, warmup_episodes=0), seed=0)
    assert stationary.accuracy.shape == (100, 8)
    # same people, same draws before the switch: identical first four episodes
    assert torch.equal(stationary.accuracy[:, :4], nonstationary.accuracy[:, :4])
    mean_s, mean_n = stationary.accuracy.mean(0), nonstationary.accuracy.mean(0)
    assert mean_s[3] > mean_s[0] + 0.2, "learning from corrections should raise accuracy"
    assert mean_n[4] < mean_s[4] - 0.2, "the unannounced switch should cost accuracy"
    assert mean_n[7] > mean_n[4], "and the agent should recover"


def test_warmup_episodes_come_first_and_are_labelled_up_to_zero(population):
    with_warmup = run_protocol(agent(30), population, "test", Protocol("stationary", 5, 2, warmup_episodes=2), num_people=30)
    without = run_protocol(agent(30), population, "test", Protocol("stationary", 7, 2, warmup_episodes=0), num_people=30)
    assert with_warmup.accuracy.shape == (30, 7)
    assert torch.equal(with_warmup.accuracy, without.accuracy)  # the warm-up is played like any other episode
    assert Protocol("stationary", 5, 2, warmup_episodes=2).labels == [-1, 0, 1, 2, 3, 4, 5]
    # the switch counts scored episodes: after warm-up 1 + switch_after 2, i.e. in played episode index 3
    ns = run_protocol(agent(30), population, "test", Protocol("nonstationary", 5, 2, warmup_episodes=1), num_people=30)
    st = run_protocol(agent(30), population, "test", Protocol("stationary", 5, 2, warmup_episodes=1), num_people=30)
    assert torch.equal(ns.accuracy[:, :3], st.accuracy[:, :3]) and not torch.equal(ns.accuracy[:, 3], st.accuracy[:, 3])


def test_accuracy_choice_skips_the_forced_last_placement(population):
    """small: 5 objects into 5 locations, so the last of the 5 decisions is forced (always right)."""
    result = run_protocol(agent(40), population, "test", Protocol("stationary", 3, 1, warmup_episodes=0), num_people=40)
    # every episode: accuracy = (4 * accuracy_choice + 1) / 5
    torch.testing.assert_close(result.accuracy, (4 * result.accuracy_choice + 1) / 5)
    assert (result.accuracy_choice < result.accuracy).any()


def test_the_authors_episode_accuracy_is_their_rolling_window_in_the_switch_and_every_decision_elsewhere(population):
    """Fact 5 (issue 16): BLR-HAC's and Linear's switching evaluator scores an episode as (its 4 counted decisions
    right + the last counted one of the same person's episode before) / 5; the stationary runs and the Online
    Transformer's switching run keep every decision (``accuracy``). The decisions themselves are the same."""
    protocol = Protocol("nonstationary", 4, 2, warmup_episodes=1)
    switched = run_protocol(agent(30), population, "test", protocol, num_people=30, record=True)
    assert torch.equal(switched.accuracy_first, switched.correct[:, :, 0].double())  # each episode's first decision
    stationary = run_protocol(agent(30), population, "test", Protocol("stationary", 4, 2, warmup_episodes=1), num_people=30)
    assert torch.equal(stationary.accuracy_authors, stationary.accuracy)
    choice_right = 4 * switched.accuracy_choice
    first = [0, protocol.warmup_episodes + protocol.switch_after]  # the person's first episode, and the partner's
    torch.testing.assert_close(switched.accuracy_authors[:, first], choice_right[:, first] / 5)
    later = [e for e in range(protocol.total_episodes) if e not in first]
    carried = 5 * switched.accuracy_authors[:, later] - choice_right[:, later]
    assert set(carried.round().unique().tolist()) <= {0.0, 1.0} and carried.sum() > 0
    torch.manual_seed(0)
    psi = make_model("small", ModelConfig(history=6, d_model=16, num_layers=1, num_heads=2))
    ot = run_protocol(OnlineTransformerAgent(psi, 6, lr=1e-3, sgd_steps=1), population, "test", protocol, num_people=6)
    assert torch.equal(ot.accuracy_authors, ot.accuracy)


def test_stationary_pairs_cut_the_authors_blocks_into_one_row_per_person(population):
    """Stationary blocks of 2 (their reload_every, issue 16 fact 11) play what nonstationary blocks of 2 with twice
    the episodes play (the blocks switching reference evaluator checks those): the block's first person after its
    warm-up, then the second with nothing reset; each person's row is the block's warm-up and their own episodes,
    in the people's order."""
    people, each = 10, 3
    pairs = Protocol("stationary", each, 1, warmup_episodes=1, block=2)
    blocks = Protocol("nonstationary", 2 * each, each, warmup_episodes=1, block=2)
    stationary = run_protocol(agent(people // 2), population, "test", pairs, seed=3, num_people=people)
    switching = run_protocol(agent(people // 2), population, "test", blocks, seed=3, num_people=people)
    assert stationary.accuracy.shape == (people, 1 + each) and stationary.partners is None
    order = person_blocks(people, 2, derive_seed(3, "blocks"))
    for unit, (first, second) in enumerate(order):
        for metric in ("accuracy", "accuracy_choice", "accuracy_first"):
            mine, theirs = getattr(stationary, metric), getattr(switching, metric)
            assert torch.equal(mine[first], theirs[unit, : 1 + each]), (metric, unit)
            assert torch.equal(mine[second, 1:], theirs[unit, 1 + each:]), (metric, unit)
            assert torch.equal(mine[second, :1], theirs[unit, :1])  # the block's warm-up, not one of their own
    assert Protocol("stationary", 20, 10, block=2).turn == 20 and Protocol("nonstationary", 20, 10, block=2).turn == 10


def test_random_derangement_has_no_fixed_points_and_is_seeded():
    for seed in range(20):
        perm = random_derangement(100, seed)
        assert (perm != torch.arange(100)).all() and sorted(perm.tolist()) == list(range(100))
    assert torch.equal(random_derangement(50, 3), random_derangement(50, 3))
    assert not torch.equal(random_derangement(50, 3), random_derangement(50, 4))


def test_random_switch_mixes_same_and_cross_mode_partners(population):
    """The bug this replaces: a cyclic shift over round-robin modes made every partner same-mode or none."""
    modes = population["test"].mode_id
    shares = []
    for seed in range(12):
        partners = switch_partners(modes, seed, "random")
        same = modes[partners] == modes
        assert same.any() and (~same).any(), f"seed {seed}: partners all of one kind"
        shares.append(float(same.double().mean()))
    near = len(population.near_modes)
    assert abs(sum(shares) / len(shares) - 1 / near) < 0.1  # ~ chance that a random other person shares the mode


def test_cross_mode_switch_never_stays_in_the_mode(population):
    modes = population["test"].mode_id
    partners = switch_partners(modes, 0, "cross_mode")
    assert (modes[partners] != modes).all()
    result = run_protocol(agent(), population, "test", Protocol("nonstationary", 4, 2, switch="cross_mode"), seed=0)
    assert result.same_mode_share == 0.0
    result = run_protocol(agent(), population, "test", Protocol("nonstationary", 4, 2), seed=0)
    assert 0.0 < result.same_mode_share < 1.0
    assert result.same_mode_share == float((modes[result.partners] == modes).double().mean())


def test_protocol_is_deterministic(population):
    protocol = Protocol("nonstationary", 6, 3)
    a = run_protocol(agent(20), population, "test_far", protocol, seed=1, num_people=20)
    b = run_protocol(agent(20), population, "test_far", protocol, seed=1, num_people=20)
    assert torch.equal(a.accuracy, b.accuracy) and torch.equal(a.partners, b.partners)


class Probe(LinearAgent):
    """A real Linear agent that records every key it is handed (what an agent could read)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen = set()

    def act(self, tensordict):
        self.seen |= set(tensordict.keys(True, True))
        return super().act(tensordict)

    def learn(self, tensordict):
        self.seen |= set(tensordict.keys(True, True))
        return super().learn(tensordict)


def test_agents_never_receive_theta_or_regret(population):
    probe = Probe("small", 10, update="perceptron", lr=1.0)
    run_protocol(probe, population, "test", Protocol("nonstationary", 3, 1), num_people=10)
    leaves = {k if isinstance(k, str) else k[-1] for k in probe.seen}
    assert keys.OBJECT in leaves and keys.CORRECTION in leaves
    assert keys.THETA not in leaves and keys.REGRET not in leaves and keys.PREFERENCE_ID not in leaves


@pytest.mark.parametrize(
    "kwargs, match",
    [(dict(setting="sometimes"), "setting"), (dict(setting="nonstationary", switch_after=0), "switch_episode"),
     (dict(episodes=20, switch_after=20), "switch_episode"), (dict(episodes=1, switch_after=1), "episodes"),
     (dict(warmup_episodes=-1), "adapt.warmup_episodes"), (dict(switch="nearest"), "adapt.switch")],
)
def test_bad_protocol_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Protocol(**kwargs)


def test_check_protocol_names_the_field():
    with pytest.raises(ValueError, match="setting"):
        check_protocol("sometimes", 20, 10)


def test_agent_batch_must_match_people(population):
    with pytest.raises(ValueError, match="batch_size"):
        run_protocol(agent(10), population, "test", Protocol("stationary", 4, 2))


def test_rows_average_seeds_per_person_then_ci_over_people():
    """Seeds repeat the same people: the CI is over people of their seed-averaged accuracy, never over S*P."""
    gen = torch.Generator().manual_seed(0)
    person = torch.rand(30, 1, generator=gen, dtype=torch.float64)
    results = [ProtocolResult((person + 0.05 * torch.randn(30, 4, generator=gen, dtype=torch.float64)).clamp(0, 1),
                              person.expand(30, 4).clone(), None, float("nan")) for _ in range(3)]
    rows = adaptation_rows("small", "test", "stationary", "linear", results, [0, 1, 2, 3], decisions=5)
    assert [r["episode"] for r in rows] == [0, 1, 2, 3] and set(ADAPTATION_COLUMNS) <= set(rows[0])
    stacked = torch.stack([r.accuracy for r in results])
    mean, low, high = mean_ci(stacked[:, :, 1].mean(0))
    assert rows[1]["accuracy"] == pytest.approx(mean) and rows[1]["ci_low"] == pytest.approx(low)
    _, pooled_low, _ = mean_ci(stacked[:, :, 1].reshape(-1))
    assert rows[1]["ci_low"] < pooled_low  # honest: wider than pooling seeds x people
    _, seed_low, seed_high = mean_ci(stacked[:, :, 1].mean(1))
    assert rows[1]["seed_ci_low"] == pytest.approx(seed_low) and rows[1]["seeds"] == 3 and rows[1]["people"] == 30
    assert rows[1]["accuracy_choice"] == pytest.approx(float(person.mean()))


def test_rows_summary_csv_and_figure(population, tmp_path):
    protocol = Protocol("nonstationary", 6, 3)
    results = [run_protocol(agent(30), population, "test", protocol, seed=k, num_people=30) for k in range(3)]
    rows = adaptation_rows("small", "test", "nonstationary", "linear", results, protocol.labels, decisions=5)
    assert [r["episode"] for r in rows] == [0, 1, 2, 3, 4, 5, 6]
    assert not math.isnan(rows[0]["seed_ci_low"]) and rows[0]["seeds"] == 3
    summary = switch_summary(rows, 3, {("ours", "small", "test", "linear"): ("random", 0.25)})
    assert summary[0]["drop"] == pytest.approx(rows[3]["accuracy"] - rows[4]["accuracy"])
    assert summary[0]["switch"] == "random" and summary[0]["same_mode_share"] == 0.25
    path = write_csv(tmp_path / "adaptation.csv", rows, ADAPTATION_COLUMNS)
    back = read_csv(path)
    assert list(back[0]) == list(ADAPTATION_COLUMNS) and len(back) == 7
    png = adaptation_figure(back, "nonstationary", tmp_path / "fig.png", switch_after=3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    # a study of one protocol other than ours (adapt.py protocol=authors_rack, or authors) draws its own rows
    for protocol, names in (("authors_rack", {"nonstationary"}), ("authors", {"nonstationary_authors"})):
        figures = adaptation_figures([{**r, "protocol": protocol} for r in back], ["nonstationary"], tmp_path / protocol, 3)
        assert set(figures) == names and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in figures.values())


def test_mean_ci_matches_t_interval():
    values = torch.tensor([0.2, 0.4, 0.6, 0.8])
    mean, low, high = mean_ci(values)
    assert mean == pytest.approx(0.5)
    assert high - mean == pytest.approx(3.182 * values.std().item() / 2, rel=1e-4)
    assert mean_ci(torch.tensor([0.3], dtype=torch.float64)) == (0.3, 0.3, 0.3)
