"""Summary statistics for result tables: means with 95% confidence intervals over people (or seeds)."""

from __future__ import annotations

import math

import torch

#: Two-sided 95% quantiles of Student's t for small samples (df -> quantile); large df use the normal 1.96.
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262, 10: 2.228,
        15: 2.131, 20: 2.086, 30: 2.042, 60: 2.000, 120: 1.980}


def t95(df: int) -> float:
    """The 97.5% quantile of Student's t with ``df`` degrees of freedom: the tabulated value at the nearest
    df at or below (slightly conservative between table rows), 1.96 from 1000 on."""
    if df < 1:
        return math.nan
    if df >= 1000:
        return 1.96
    return _T95[max(k for k in _T95 if k <= df)]


def mean_ci(values: torch.Tensor) -> tuple[float, float, float]:
    """Mean and 95% t-interval of per-person (or per-seed) values; a single value has a zero-width interval."""
    values = torch.as_tensor(values, dtype=torch.float64).flatten()
    n = values.numel()
    if n == 0:
        raise ValueError("mean_ci: no values")
    mean = float(values.mean())
    if n == 1:
        return mean, mean, mean
    half = t95(n - 1) * float(values.std(unbiased=True)) / math.sqrt(n)
    return mean, mean - half, mean + half
