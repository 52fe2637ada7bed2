"""The simulated person: the batched implementation agrees with the readable rule, and both follow the paper."""

import numpy as np
import pytest
import torch

from blrhac_rl.person import BatchedPerson, draw_objects, rank_pairs, reference_choice
from blrhac_rl.presets import PersonConfig, available_presets, load_preset
from capacity_presets import CAPACITY_IDS, CAPACITY_PRESETS

ARGMAX = PersonConfig("greedy", 0.0)


def _start(config, theta, objects, seed=0, capacity=None):
    gen = torch.Generator().manual_seed(seed)
    return BatchedPerson.start(config, theta, objects, rank_pairs(theta, gen), capacity), gen


def _greedy_order(theta, objects):
    """The batched person's whole argmax episode: [(a_h, a_c), ...] for one person."""
    theta = torch.as_tensor(theta, dtype=torch.float32)[None]
    person, gen = _start(ARGMAX, theta, torch.as_tensor([objects]))
    order = []
    for _ in objects:
        obj, loc = person.choose(gen)
        order.append((int(obj), int(loc)))
        person.place(obj, loc)
    return order


def _reference_order(config, theta, objects, rng):
    theta = np.asarray(theta, dtype=np.float32)
    remaining = np.bincount(objects, minlength=theta.shape[0])
    vacant = np.ones(theta.shape[1], dtype=bool)
    order = []
    for _ in objects:
        obj, loc = reference_choice(config, theta, remaining, vacant, rng)
        order.append((obj, loc))
        remaining[obj] -= 1
        vacant[loc] = False
    return order


@pytest.mark.parametrize("name", [*available_presets(), *CAPACITY_PRESETS], ids=[*available_presets(), *CAPACITY_IDS])
def test_batched_argmax_person_matches_reference_stepwise(name):
    preset = load_preset(name)
    o, l, n, b = preset.num_objects, preset.num_locations, preset.horizon, 6
    gen = torch.Generator().manual_seed(11)
    theta = torch.rand((b, o, l), generator=gen) * 2 - 1
    objects = draw_objects(b, o, n, preset.replacement, gen)
    capacity = torch.tensor(preset.capacities)
    person, gen = _start(ARGMAX, theta, objects, capacity=capacity)
    remaining = [np.bincount(objects[i].numpy(), minlength=o) for i in range(b)]
    free = [np.array(preset.capacities) for _ in range(b)]
    rng = np.random.default_rng(0)
    for _ in range(n):
        obj, loc = person.choose(gen)
        for i in range(b):
            expected = reference_choice(ARGMAX, theta[i].numpy(), remaining[i], free[i] > 0, rng)
            assert (int(obj[i]), int(loc[i])) == expected
            remaining[i][int(obj[i])] -= 1
            free[i][int(loc[i])] -= 1
        person.place(obj, loc)
        assert np.array_equal(person.counts.numpy(), np.stack(remaining))
        assert np.array_equal(person.free_places.numpy(), np.stack(free))
        assert np.array_equal(person.vacant.numpy(), np.stack(free) > 0)
    assert not person.vacant.any() or n < preset.num_places
    assert (person.counts == 0).all()


def test_a_location_of_capacity_two_takes_the_two_best_objects():
    """Every object prefers location 0 (2 places): the two best pairs there go first, then location 1 fills."""
    theta = torch.tensor([[[5.0, 1.0], [4.0, 2.0], [3.0, 0.0]]])
    person, gen = _start(ARGMAX, theta, torch.tensor([[0, 1, 2]]), capacity=torch.tensor([2, 1]))
    order = []
    for _ in range(3):
        obj, loc = person.choose(gen)
        order.append((int(obj), int(loc)))
        person.place(obj, loc)
    assert order == [(0, 0), (1, 0), (2, 1)]
    assert person.free_places.tolist() == [[0, 0]] and not person.vacant.any()


# Greedy is over (instance, vacant location) pairs, not object by object: type 1 holds the global best pair
# (1, 0) = 6, so it goes first and pushes type 0 to its second-best location 1; type 2 takes what is left.
PAIR_THETA = [[5.0, 4.0, 0.0], [6.0, 0.0, 0.0], [0.5, 0.0, 1.0]]


@pytest.mark.parametrize(
    "theta, objects, expected",
    [
        ([[9, 1, 2], [3, 8, 4], [5, 6, 7]], [0, 1, 2], [(0, 0), (1, 1), (2, 2)]),
        (PAIR_THETA, [0, 1, 2], [(1, 0), (0, 1), (2, 2)]),
        (PAIR_THETA, [2, 0, 1], [(1, 0), (0, 1), (2, 2)]),
        (PAIR_THETA, [0, 0, 2], [(0, 0), (0, 1), (2, 2)]),
        (PAIR_THETA, [2, 2, 2], [(2, 2), (2, 0), (2, 1)]),
    ],
)
def test_greedy_order_on_hand_made_theta(theta, objects, expected):
    assert _greedy_order(theta, objects) == expected
    assert _reference_order(ARGMAX, theta, objects, np.random.default_rng(0)) == expected


def test_ties_are_broken_at_random():
    o = l = 5
    b = 400
    theta = torch.zeros((b, o, l))
    objects = torch.arange(o).expand(b, o)
    person, gen = _start(ARGMAX, theta, objects, seed=3)
    obj, loc = person.choose(gen)
    assert len(set(loc.tolist())) == l
    assert len(set(obj.tolist())) == o
    assert max(np.bincount(loc.numpy(), minlength=l)) < 0.35 * b
    rng = np.random.default_rng(3)
    picks = [reference_choice(ARGMAX, np.zeros((o, l)), np.ones(o), np.ones(l, bool), rng) for _ in range(200)]
    assert len(set(picks)) > 15


def test_ties_only_among_the_best_pairs():
    """Random tie-breaking refines theta's order: a tied best pair is taken, never a worse one."""
    b = 400
    theta = torch.zeros((b, 3, 3))
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0
    person, gen = _start(ARGMAX, theta, torch.tensor([[0, 1, 2]]).expand(b, 3), seed=4)
    obj, loc = person.choose(gen)
    pairs = set(zip(obj.tolist(), loc.tolist()))
    assert pairs == {(0, 0), (1, 1)}
    rng = np.random.default_rng(4)
    ref = {reference_choice(ARGMAX, theta[0].numpy(), np.ones(3), np.ones(3, bool), rng) for _ in range(100)}
    assert ref == {(0, 0), (1, 1)}


def test_uniform_pick_takes_instances_in_proportion_and_places_them_best():
    config = PersonConfig("uniform", 0.0)
    b, o, l = 4000, 5, 5
    gen = torch.Generator().manual_seed(0)
    theta = (torch.rand((o, l), generator=gen) * 2 - 1).expand(b, o, l)
    objects = torch.tensor([0, 0, 0, 1, 2]).expand(b, 5)
    person, gen = _start(config, theta, objects)
    obj, loc = person.choose(gen)
    freq = np.bincount(obj.numpy(), minlength=o) / b
    np.testing.assert_allclose(freq, [0.6, 0.2, 0.2, 0, 0], atol=0.04)
    assert torch.equal(loc, theta[0].argmax(1)[obj])
    rng = np.random.default_rng(0)
    counts = np.array([3, 1, 1, 0, 0])
    ref = [reference_choice(config, theta[0].numpy(), counts, np.ones(l, bool), rng) for _ in range(1000)]
    ref_freq = np.bincount([p[0] for p in ref], minlength=o) / len(ref)
    np.testing.assert_allclose(ref_freq, [0.6, 0.2, 0.2, 0, 0], atol=0.05)
    assert all(loc == int(theta[0, obj].argmax()) for obj, loc in ref)


def _boltzmann_first_pairs(temperature, theta, b=4000):
    config = PersonConfig("greedy", temperature)
    o, l = theta.shape
    person, gen = _start(config, theta.expand(b, o, l), torch.arange(o).expand(b, o))
    obj, loc = person.choose(gen)
    return obj * l + loc


def test_high_temperature_is_near_uniform():
    theta = torch.linspace(-1, 1, 25).reshape(5, 5)
    flat = _boltzmann_first_pairs(1e3, theta)
    counts = np.bincount(flat.numpy(), minlength=25)
    assert counts.min() > 100 and counts.max() < 225
    rng = np.random.default_rng(0)
    config = PersonConfig("greedy", 1e3)
    ref = [reference_choice(config, theta.numpy(), np.ones(5), np.ones(5, bool), rng) for _ in range(1500)]
    ref_counts = np.bincount([o * 5 + l for o, l in ref], minlength=25)
    assert ref_counts.min() > 25 and ref_counts.max() < 100


def test_moderate_temperature_prefers_better_pairs():
    theta = torch.linspace(-1, 1, 25).reshape(5, 5)
    counts = np.bincount(_boltzmann_first_pairs(0.5, theta).numpy(), minlength=25)
    assert counts[24] > counts[12] > counts[0] > 0


def test_low_temperature_matches_argmax():
    gen = torch.Generator().manual_seed(1)
    theta = (torch.randperm(25, generator=gen).float() / 10).reshape(5, 5)
    objects = [0, 1, 1, 3, 4]
    expected = _greedy_order(theta, objects)
    config = PersonConfig("greedy", 1e-3)
    b = 50
    person, pgen = _start(config, theta.expand(b, 5, 5), torch.tensor(objects).expand(b, 5))
    for obj_expected, loc_expected in expected:
        obj, loc = person.choose(pgen)
        assert (obj == obj_expected).all() and (loc == loc_expected).all()
        person.place(obj, loc)
    assert _reference_order(config, theta.numpy(), objects, np.random.default_rng(0)) == expected


@pytest.mark.parametrize("capacity", [None, [2, 1, 3, 1, 2]], ids=["one_each", "mixed"])
@pytest.mark.parametrize(
    "config", [PersonConfig("uniform", 0.5), PersonConfig("greedy", 0.5), PersonConfig("uniform", 0.0)]
)
def test_stochastic_people_make_valid_choices(config, capacity):
    b, o, l = 64, 6, 5
    n = 5 if capacity is None else sum(capacity)
    gen = torch.Generator().manual_seed(2)
    theta = torch.randn((b, o, l), generator=gen)
    objects = draw_objects(b, o, n, True, gen)
    person, gen = _start(config, theta, objects, capacity=None if capacity is None else torch.tensor(capacity))
    rng = np.random.default_rng(2)
    for _ in range(n):
        counts, vacant, free = person.counts.clone(), person.vacant.clone(), person.free_places.clone()
        obj, loc = person.choose(gen)
        rows = torch.arange(b)
        assert (counts[rows, obj] > 0).all() and vacant[rows, loc].all()
        for i in range(0, b, 8):
            ref_obj, ref_loc = reference_choice(config, theta[i].numpy(), counts[i].numpy(), vacant[i].numpy(), rng)
            assert counts[i, ref_obj] > 0 and vacant[i, ref_loc]
        person.place(obj, loc)
        assert torch.equal(person.free_places[rows, loc], free[rows, loc] - 1)
    assert (person.counts == 0).all() and not person.vacant.any()


def test_draw_objects():
    gen = torch.Generator().manual_seed(0)
    with_rep = draw_objects(500, 5, 5, True, gen)
    assert with_rep.shape == (500, 5) and with_rep.min() == 0 and with_rep.max() == 4
    assert (with_rep.sort(1).values.diff(dim=1) == 0).any()
    without = draw_objects(500, 12, 8, False, gen)
    assert without.shape == (500, 8) and without.max() == 11
    assert (without.sort(1).values.diff(dim=1) > 0).all()
