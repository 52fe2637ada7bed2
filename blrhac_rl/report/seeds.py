"""Tables over seeds: every seed is a whole reproduction (its own population, data, models and protocols), so a
seed is the independent unit; a cell is the mean over seeds with a 95% t-interval over the seeds' values.

With one seed the seed's own rows are kept as they are (intervals over people)."""

from __future__ import annotations

from typing import Mapping, Sequence

from ..evaluation.stats import mean_ci

#: metric column -> its interval columns, in the adaptation and zero-shot tables
INTERVALS = {"accuracy": ("ci_low", "ci_high"), "accuracy_choice": ("choice_ci_low", "choice_ci_high")}


def over_seeds(
    per_seed: Mapping[int, Sequence[dict]], key: Sequence[str], metrics: Mapping[str, tuple[str, str] | None]
) -> list[dict]:
    """One row per ``key`` present in every seed: each metric's mean over seeds and, where ``metrics`` names
    interval columns, its 95% CI over seeds; ``seeds`` counts them and ``<metric>_per_seed`` lists the values."""
    seeds = list(per_seed)
    if len(seeds) == 1:
        return [dict(r, seeds=r.get("seeds", 1)) for r in per_seed[seeds[0]]]
    groups: dict[tuple, dict[int, dict]] = {}
    for seed in seeds:
        for r in per_seed[seed]:
            groups.setdefault(tuple(r[k] for k in key), {})[seed] = r
    out = []
    for values, by_seed in groups.items():
        if len(by_seed) != len(seeds):
            continue
        row = dict(zip(key, values))
        first = by_seed[seeds[0]]
        for column, interval in metrics.items():
            if any(by_seed[s].get(column) in ("", None) for s in seeds):  # not a number here (never asked: no tau; an older CSV)
                continue
            numbers = [float(by_seed[s][column]) for s in seeds]
            mean, low, high = mean_ci(numbers)
            row[column] = mean
            if interval is not None:
                row[interval[0]], row[interval[1]] = low, high
            row[f"{column}_per_seed"] = " ".join(f"{v:.3f}" for v in numbers)
        for column in first:
            row.setdefault(column, first[column])
        row["seeds"] = len(seeds)
        out.append(row)
    return out


def judged(verdicts: Sequence[tuple[bool | None, str]], seeds: Sequence[int]) -> tuple[str, str]:
    """A claim over seeds: ("holds in k/S seeds" or "not checkable", the per-seed evidence)."""
    checkable = [ok for ok, _ in verdicts if ok is not None]
    if not checkable:
        verdict = "not checkable (missing rows)"
    else:
        held = sum(bool(ok) for ok in checkable)
        verdict = f"holds in {held}/{len(verdicts)} seed{'s' if len(verdicts) > 1 else ''}"
    evidence = " · ".join(f"seed {s}: {text}" for s, (_, text) in zip(seeds, verdicts))
    return verdict, evidence
