"""The one latency helper: every ``compute.csv`` and ``benchmark.json`` latency comes from :func:`latency_us`,
so the two cannot disagree by construction; and :class:`Stopwatch`, the wall time of a run's stages."""

from __future__ import annotations

import contextlib
import json
import math
import os
import statistics
import time
from pathlib import Path
from typing import Any, Callable

import torch

from . import checks


def _synchronize() -> None:
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def latency_us(
    fn: Callable[..., Any], *args, warmup: int = 10, repeats: int = 100, no_grad: bool = False, **kwargs
) -> dict[str, float]:
    """Wall-clock latency of ``fn(*args, **kwargs)`` in microseconds: ``median`` and ``p99`` over ``repeats``.

    Each call is timed on its own with ``time.perf_counter_ns`` (after ``warmup`` untimed calls; CUDA is
    synchronised around each call when in use), because a p99 needs per-call times, which
    ``torch.utils.benchmark.Timer`` does not give. ``no_grad=True`` runs every call under ``torch.no_grad()``.
    p99 is the nearest-rank 99th percentile.
    """
    checks.integer(warmup, "warmup", 0)
    checks.integer(repeats, "repeats", 1)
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
    return latency_summary(times)


def latency_summary(times) -> dict[str, float]:
    """``median`` and nearest-rank ``p99`` of measured times (any unit; also the served round trips')."""
    times = sorted(times)
    if not times:
        raise ValueError("latency_summary: no times measured")
    return {
        "median": float(statistics.median(times)),
        "p99": float(times[max(0, math.ceil(0.99 * len(times)) - 1)]),
    }


class Stopwatch:
    """Wall seconds per named stage, written atomically as JSON (``stages``, ``total_s`` and any extras)."""

    def __init__(self):
        self.start, self.stages, self.extra = time.perf_counter(), {}, {}

    @contextlib.contextmanager
    def __call__(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stages[name] = round(self.stages.get(name, 0.0) + time.perf_counter() - start, 2)

    def write(self, path: Path) -> None:
        data = {"stages": self.stages, "total_s": round(time.perf_counter() - self.start, 2), **self.extra}
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(data, indent=2))
        os.replace(tmp, path)
