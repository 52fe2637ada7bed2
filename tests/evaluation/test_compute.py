"""Compute accounting on tiny known functions: FLOP counts and latency statistics."""


import pytest
import torch

from blrhac_rl.evaluation.compute import count_flops, count_update_flops


def test_matmul_flops_are_two_m_n_k():
    a, b = torch.randn(3, 7), torch.randn(7, 5)
    assert count_flops(torch.matmul, a, b) == 2 * 3 * 5 * 7
    weight = torch.randn(11, 7)
    assert count_flops(torch.nn.functional.linear, a, weight=weight) == 2 * 3 * 11 * 7


def test_elementwise_ops_count_as_zero():
    x = torch.randn(100, 100)
    assert count_flops(lambda t: (t + 1).exp().sum(), x) == 0


def test_update_flops_report_each_figure():
    perceptron = count_update_flops("perceptron", 5, 7, batch_size=3)
    assert perceptron == {"flop_counter": 0, "analytic": 3 * 2, "dense_apply": 3 * 2 * 5 * 7}
    logistic = count_update_flops("logistic", 5, 7, num_vacant=4)
    assert logistic == {"flop_counter": 0, "analytic": 6 * 4, "dense_apply": 2 * 5 * 7}
    assert count_update_flops("logistic", 5, 7)["analytic"] == 6 * 7


def test_update_flops_reject_bad_arguments():
    with pytest.raises(ValueError, match="perceptron"):
        count_update_flops("hinge", 5, 5)
    with pytest.raises(ValueError, match="num_vacant"):
        count_update_flops("logistic", 5, 5, num_vacant=6)
    with pytest.raises(ValueError, match="num_objects"):
        count_update_flops("logistic", 0, 5)
