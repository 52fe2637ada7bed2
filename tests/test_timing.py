"""The one latency helper: microseconds, ordering, no_grad only when asked, bad counts refused."""

import math
import time

import pytest
import torch

from blrhac_rl.timing import latency_us


def test_latency_is_positive_finite_and_ordered():
    a = torch.randn(16, 16)
    stats = latency_us(torch.matmul, a, a, warmup=2, repeats=50)
    assert set(stats) == {"median", "p99"}
    assert all(math.isfinite(v) and v > 0 for v in stats.values())
    assert stats["p99"] >= stats["median"]


def test_latency_measures_in_microseconds():
    stats = latency_us(time.sleep, 0.002, warmup=0, repeats=5)
    assert 2000 <= stats["median"] < 200_000


def test_latency_no_grad_only_when_asked():
    seen = []

    def probe():
        seen.append(torch.is_grad_enabled())

    latency_us(probe, warmup=1, repeats=3, no_grad=True)
    latency_us(probe, warmup=1, repeats=3)
    assert seen == [False] * 4 + [True] * 4


def test_latency_rejects_bad_counts():
    with pytest.raises(ValueError, match="repeats"):
        latency_us(lambda: None, repeats=0)
    with pytest.raises(ValueError, match="warmup"):
        latency_us(lambda: None, warmup=-1)
