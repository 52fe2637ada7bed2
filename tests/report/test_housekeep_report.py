"""The measurements of the section "Real preferences": the spread statistics on hand-made choices, and the test of
annotation index j, which must find a person where one is planted and none where the indices are shuffled."""

import numpy as np
import pytest

from blrhac_rl.housekeep import Annotations
from blrhac_rl.report import housekeep as section
from blrhac_rl.report.housekeep import choice_stats, cross_object_accuracy, index_test


def test_choice_stats_on_hand_made_first_choices():
    stats = choice_stats(np.array([[0, 0, 1, 1], [2, 2, 2, 2]]), 3)
    assert stats["entropy_bits"] == pytest.approx(0.5)
    assert stats["majority_share"] == pytest.approx(0.75)
    assert stats["effective_modes"] == pytest.approx(1.5)
    assert stats["distinct"] == pytest.approx(1.5)


def test_cross_object_accuracy_finds_people_who_agree_across_objects():
    rng = np.random.default_rng(0)
    o, p, l = 12, 10, 6
    kind = rng.integers(0, 2, p)  # two kinds of people, each with its own place per object
    places = rng.integers(0, l, (o, 2))
    first = places[:, kind]  # (O, P)
    majority, person = cross_object_accuracy(np.eye(l)[first])
    assert person == pytest.approx(1.0) and majority < 0.9
    scattered = rng.integers(0, l, (o, p))
    majority, person = cross_object_accuracy(np.eye(l)[scattered])
    assert person - majority < 0.1


def _annotations(ranks_ojl: np.ndarray) -> Annotations:
    o, j, l = ranks_ojl.shape
    return Annotations(ranks_ojl.transpose(2, 0, 1).astype(np.int8), tuple(f"obj{i}" for i in range(o)),
                       tuple(f"room|place{i}" for i in range(l)), {})


def _planted(person: bool, seed=0, o=40, j=10, l=8):
    """Each annotation ranks one place first; with ``person``, index j's first choice is its favourite place
    on most objects (a person across objects), else every annotation's first choice is drawn on its own."""
    rng = np.random.default_rng(seed)
    favourite = rng.integers(0, l, j)
    first = np.where(rng.random((o, j)) < (0.6 if person else 0.0), favourite, rng.integers(0, l, (o, j)))
    ranks = np.zeros((o, j, l), dtype=np.int64)
    np.put_along_axis(ranks, first[..., None], 1, -1)
    return _annotations(ranks)


def test_the_index_test_finds_a_planted_person(monkeypatch):
    monkeypatch.setattr(section, "PERMUTATIONS", 200)
    found = index_test(_planted(True), "room")
    assert found.choice_p < 0.01 and found.choice_z > 3
    assert found.acc_person > found.acc_shuffled + 0.1
    none = index_test(_planted(False), "room")
    assert none.choice_p > 0.01 and abs(none.acc_person - none.acc_shuffled) < 0.05
    assert index_test(_planted(True), "room") == found  # seeded: the same numbers every time
