"""Field checks shared by every config and constructor: each raises :class:`ConfigError` naming the field.

Configs call them once in ``__post_init__``; nothing downstream re-checks a validated config.
"""

from __future__ import annotations

import math
from numbers import Real
from typing import Any, Mapping

from .errors import ConfigError


def integer(value: Any, name: str, low: int | None = None) -> int:
    """An ``int`` (not a bool) that is at least ``low``."""
    if isinstance(value, bool) or not isinstance(value, int) or (low is not None and value < low):
        bound = "" if low is None else f" >= {low}"
        raise ConfigError(f"{name}: expected an integer{bound}, got {value!r}")
    return value


def positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{name}: expected a positive integer, got {value!r}")
    return value


def number(value: Any, name: str, low: float | None = None, strict: bool = False, high: float | None = None) -> float:
    """A finite real; ``low`` is an inclusive bound (exclusive with ``strict``), ``high`` exclusive."""
    ok = not isinstance(value, bool) and isinstance(value, Real) and math.isfinite(value)
    ok = ok and (low is None or (value > low if strict else value >= low)) and (high is None or value < high)
    if not ok:
        parts = []
        if low is not None:
            parts.append(f"{'>' if strict else '>='} {low}")
        if high is not None:
            parts.append(f"< {high}")
        bound = f" {' and '.join(parts)}" if parts else ""
        raise ConfigError(f"{name}: expected a finite number{bound}, got {value!r}")
    return float(value)


def learning_rate(value: Any, name: str = "lr", allow_zero: bool = True) -> float:
    """A finite learning rate, >= 0 (0 freezes a learner) or > 0 where a study needs it to learn."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value < 0 or (
        value == 0 and not allow_zero
    ):
        bound = ">= 0" if allow_zero else "> 0"
        raise ConfigError(f"{name}: expected a finite learning rate {bound}, got {value!r}")
    return float(value)


def choice(value: Any, name: str, options) -> str:
    options = list(options)
    if not isinstance(value, str) or value not in options:
        raise ConfigError(f"{name}: expected one of {options}, got {value!r}")
    return value


def differences(have: Any, want: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted field, have, want) for every leaf where two nested mappings differ, in sorted field order."""
    if isinstance(have, Mapping) and isinstance(want, Mapping):
        out = []
        for key in sorted(set(have) | set(want), key=str):
            name = f"{prefix}.{key}" if prefix else str(key)
            out += differences(have.get(key), want.get(key), name)
        return out
    return [] if have == want else [(prefix, have, want)]
