"""Compute accounting: FLOPs of acting and adapting (latency: :mod:`blrhac_rl.timing`).

The paper measures compute in FLOPs with FVCore; we use torch's own ``torch.utils.flop_counter.FlopCounterMode``.
Both count only the heavy operators (matmul, convolution, attention; a multiply-add counts as 2 FLOPs) and count
elementwise, indexing and reduction operators as 0. That is fair for the transformer, whose cost is matmuls, but
reports 0 for the bilinear online update, which is all index/add work. :func:`count_update_flops` therefore
reports the counter's figure *and* analytic elementwise counts of the update, each labelled with what it counts.
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from tensordict import TensorDict
from torch.utils.flop_counter import FlopCounterMode

from .. import checks, keys
from ..objectives.online import UPDATE_RULES, make_online_loss, sgd_step


def count_flops(fn: Callable[..., Any], *args, **kwargs) -> int:
    """FLOPs of ``fn(*args, **kwargs)`` as ``FlopCounterMode`` counts them (matmul/conv/attention only)."""
    with FlopCounterMode(display=False) as counter:
        fn(*args, **kwargs)
    return int(counter.get_total_flops())


def count_update_flops(
    rule: str, num_objects: int, num_locations: int, num_vacant: int | None = None, batch_size: int = 1
) -> dict[str, int]:
    """FLOPs of one online update of ``rule`` for ``batch_size`` people, three ways.

    Returns a dict of:

    - ``flop_counter``: ``FlopCounterMode``'s figure for one :func:`~blrhac_rl.objectives.online.sgd_step`
      (forward, autograd backward and the step), as FVCore-style counting sees it; 0, since nothing is a matmul.
    - ``analytic``: elementwise FLOPs of the rule computed sparsely, as a deployed robot would, per person: the
      rule's own ``analytic_flops`` (perceptron 2, logistic 6 V).
    - ``dense_apply``: 2 O L per person, the multiply and subtract of ``theta_hat - lr * grad`` that ``sgd_step``
      performs over the whole (O, L) matrix (gradient computation not included).

    ``num_vacant`` (V) defaults to L, the start of an episode.
    """
    UPDATE_RULES.check(rule, "rule")
    o = checks.integer(num_objects, "num_objects", 1)
    l = checks.integer(num_locations, "num_locations", 1)
    v = l if num_vacant is None else checks.integer(num_vacant, "num_vacant", 1)
    if v > l:
        raise ValueError(f"num_vacant: expected at most num_locations={l}, got {v}")
    b = checks.integer(batch_size, "batch_size", 1)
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
    analytic = UPDATE_RULES[rule].analytic_flops(v)
    return {
        "flop_counter": count_flops(sgd_step, make_online_loss(rule), td, 1.0),
        "analytic": b * analytic,
        "dense_apply": b * 2 * o * l,
    }
