"""Compute accounting: FLOPs and wall-clock latency of acting and adapting.

The paper measures compute in FLOPs with FVCore; we use torch's own ``torch.utils.flop_counter.FlopCounterMode``.
Both count only the heavy operators (matmul, convolution, attention; a multiply-add counts as 2 FLOPs) and count
elementwise, indexing and reduction operators as 0. That is fair for the transformer, whose cost is matmuls, but
reports 0 for the bilinear online update, which is all index/add work. :func:`count_update_flops` therefore
reports the counter's figure *and* analytic elementwise counts of the update, each labelled with what it counts.
"""

from __future__ import annotations

import contextlib
import math
import statistics
import time
from typing import Any, Callable

import torch
from tensordict import TensorDict
from torch.utils.flop_counter import FlopCounterMode

from .. import keys
from ..objectives.online import ONLINE_LOSSES, make_online_loss, sgd_step


def count_flops(fn: Callable[..., Any], *args, **kwargs) -> int:
    """FLOPs of ``fn(*args, **kwargs)`` as ``FlopCounterMode`` counts them (matmul/conv/attention only)."""
    with FlopCounterMode(display=False) as counter:
        fn(*args, **kwargs)
    return int(counter.get_total_flops())


def _check_count(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    return value


def count_update_flops(
    rule: str, num_objects: int, num_locations: int, num_vacant: int | None = None, batch_size: int = 1
) -> dict[str, int]:
    """FLOPs of one online update of ``rule`` for ``batch_size`` people, three ways.

    Returns a dict of:

    - ``flop_counter``: ``FlopCounterMode``'s figure for one :func:`~blrhac_rl.objectives.online.sgd_step`
      (forward, autograd backward and the step), as FVCore-style counting sees it; 0, since nothing is a matmul.
    - ``analytic``: elementwise FLOPs of the rule computed sparsely, as a deployed robot would, per person:
      perceptron 2 (theta[a_h, a_r] -= alpha; theta[a_h, a_c] += alpha; the +-1 one-hot products are free);
      logistic 6 V over the V vacant locations of row a_h: V to subtract the row max, V exponentials, V - 1 adds
      for the normaliser, V divisions, 1 subtraction of phi_r(a_c), V multiplies by alpha, V adds into theta_hat.
      Comparisons (max, argmax) are not counted.
    - ``dense_apply``: 2 O L per person, the multiply and subtract of ``theta_hat - lr * grad`` that ``sgd_step``
      performs over the whole (O, L) matrix (gradient computation not included).

    ``num_vacant`` (V) defaults to L, the start of an episode.
    """
    if rule not in ONLINE_LOSSES:
        raise ValueError(f"rule: unknown online rule {rule!r}; expected one of {sorted(ONLINE_LOSSES)}")
    o = _check_count(num_objects, "num_objects", 1)
    l = _check_count(num_locations, "num_locations", 1)
    v = l if num_vacant is None else _check_count(num_vacant, "num_vacant", 1)
    if v > l:
        raise ValueError(f"num_vacant: expected at most num_locations={l}, got {v}")
    b = _check_count(batch_size, "batch_size", 1)
    mask = torch.zeros((b, l), dtype=torch.bool)
    mask[:, :v] = True
    td = TensorDict(
        {
            keys.THETA_HAT: torch.zeros((b, o, l)),
            keys.OBJECT: torch.zeros((b,), dtype=torch.int64),
            keys.ACTION_MASK: mask,
            keys.ACTION: torch.zeros((b,), dtype=torch.int64),
            ("next", keys.CORRECTION): torch.full((b,), v - 1, dtype=torch.int64),
        },
        batch_size=[b],
    )
    analytic = 2 if rule == "perceptron" else 6 * v
    return {
        "flop_counter": count_flops(sgd_step, make_online_loss(rule), td, 1.0),
        "analytic": b * analytic,
        "dense_apply": b * 2 * o * l,
    }


def _synchronize() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def latency_us(
    fn: Callable[..., Any], *args, warmup: int = 10, repeats: int = 100, no_grad: bool = False, **kwargs
) -> dict[str, float]:
    """Wall-clock latency of ``fn(*args, **kwargs)`` in microseconds: ``median`` and ``p99`` over ``repeats``.

    Each call is timed on its own with ``time.perf_counter_ns`` (after ``warmup`` untimed calls; CUDA is
    synchronised around each call when in use). ``no_grad=True`` runs every call under ``torch.no_grad()``.
    p99 is the nearest-rank 99th percentile.
    """
    _check_count(warmup, "warmup", 0)
    _check_count(repeats, "repeats", 1)
    times = []
    with torch.no_grad() if no_grad else contextlib.nullcontext():
        for _ in range(warmup):
            fn(*args, **kwargs)
        _synchronize()
        for _ in range(repeats):
            start = time.perf_counter_ns()
            fn(*args, **kwargs)
            _synchronize()
            times.append((time.perf_counter_ns() - start) / 1e3)
    times.sort()
    return {
        "median": float(statistics.median(times)),
        "p99": float(times[max(0, math.ceil(0.99 * len(times)) - 1)]),
    }
