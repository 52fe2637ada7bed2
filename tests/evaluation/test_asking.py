"""Asking when unsure: the conformal threshold bounds the error of the placements made on exchangeable data,
questions and corrections add up, and recording a protocol's confidence changes nothing it computes."""

import math

import pytest
import torch

from blrhac_rl.evaluation.asking import calibrate, check_epsilons, first_corrections, scored


def calibrated_decisions(n, seed):
    """Confidences whose placements are right with exactly that probability."""
    g = torch.Generator().manual_seed(seed)
    confidence = torch.rand(n, generator=g) * 0.8 + 0.2
    return confidence, torch.rand(n, generator=g) < confidence


@pytest.mark.parametrize("epsilon", [0.05, 0.1, 0.2])
def test_the_threshold_bounds_the_error_of_the_placements_made_on_new_decisions(epsilon):
    conf, right = calibrated_decisions(20_000, 0)
    tau = calibrate(conf, right, epsilon)
    placed = conf >= tau
    assert (int((~right & placed).sum()) + 1) / (int(placed.sum()) + 1) <= epsilon  # on the calibration set
    test_conf, test_right = calibrated_decisions(20_000, 1)
    test_placed = test_conf >= tau
    error = float((~test_right & test_placed).sum() / test_placed.sum())
    assert abs(error - epsilon) < 0.02  # new decisions from the same people: within 2 points
    assert calibrate(conf, right, epsilon / 2) > tau  # a stricter target asks more


def test_ties_are_placed_together_and_an_impossible_target_always_asks():
    conf = torch.full((100,), 0.5)
    right = torch.arange(100) % 2 == 0
    assert calibrate(conf, right, 0.1) == math.inf  # placing any of them means placing all (50% wrong)
    assert calibrate(conf, right, 0.6) == 0.5
    assert calibrate(torch.tensor([0.9, 0.8]), torch.tensor([False, False]), 0.2) == math.inf


def test_questions_and_corrections_add_up_to_the_interventions():
    conf = torch.tensor([[[0.9, 0.2, 0.6, 1.0]]])
    right = torch.tensor([[[True, False, False, True]]])
    out = scored(conf, right, 0.5)
    assert (out["questions"].item(), out["corrections"].item(), out["interventions"].item()) == (1, 1, 2)
    assert scored(conf, right, -math.inf)["interventions"].item() == 2  # never asking: the corrections
    assert scored(conf, right, math.inf)["interventions"].item() == 4  # always asking: every decision
    with pytest.raises(ValueError, match="adapt.ask_epsilon"):
        check_epsilons([0.1, 1.0])


def test_regret_over_the_first_corrections_counts_decisions_up_to_the_kth_wrong_placement():
    """Two people, a warm-up episode then 2 scored episodes of 3 decisions; k = 2 corrections."""
    right = torch.tensor([
        [[False, False, False], [True, False, True], [False, True, True]],  # wrong at scored decisions 2 and 4
        [[False, False, False], [True, True, True], [True, True, False]],   # one correction in all: censored
    ])
    conf = torch.tensor([[[0.0] * 3, [0.9, 0.9, 0.2], [0.9] * 3], [[0.0] * 3, [0.9] * 3, [0.9] * 3]])
    never = first_corrections(conf, right, -math.inf, warmup=1, k=2)
    assert never["decisions"].tolist() == [4, 6] and never["interventions"].tolist() == [2, 1]
    assert never["regret"].tolist() == [0.5, 1 / 6] and never["censored"].tolist() == [0, 1]
    # asking below 0.5: person 0's third decision is a question (not a correction), so the span runs on
    asking = first_corrections(conf, right, 0.5, warmup=1, k=2)
    assert asking["decisions"].tolist() == [4, 6] and asking["interventions"].tolist() == [3, 1]
    right[0, 1, 2] = False  # that question was needed: without asking it is the second correction
    assert first_corrections(conf, right, -math.inf, warmup=1, k=2)["decisions"].tolist() == [3, 6]
