"""Asking instead of guessing: an agent asks "where does this go?" when its confidence in its placement is
below a threshold tau, chosen on the eval split for a target error rate epsilon of the placements it makes.

A question costs the person one intervention and always yields the right location; a wrong placement costs one
intervention (the correction). Either way the agent learns the person's location for that object, so asking
does not change what an agent learns: every rule here learns from (its proposal, the person's location), which
a correction and an answered question both give. So a protocol run once, recording each decision's confidence
and correctness (:func:`~blrhac_rl.evaluation.adaptation.run_protocol`'s ``record``), scores every threshold
exactly, and one run serves every epsilon.

It follows that asking can never lower the count of interventions: each question replaces a placement that
would have cost 1 with probability 1 - p <= 1. What it buys is a bounded rate of wrong placements (the
person sees at most about epsilon of the agent's placements go wrong), paid for in questions; it pays in
interventions only when a wrong placement costs the person more than a question (cost ratio r: ask when
p < 1 - 1 / r). The tables keep questions and corrections apart, so any cost ratio can be read off them.

Calibration (split conformal, selective risk): the eval decisions sorted by confidence, the k most confident
placed; tau is the confidence of the k-th, for the largest k whose corrected error (errors among them + 1) /
(k + 1) is at most epsilon (the +1 is the finite-sample term that makes the bound hold in expectation for an
exchangeable test decision). Ties at tau are placed together.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

from .. import checks
from .stats import mean_ci

#: the last two: the method's identity beside its name (its psi's loss, its rule; ``agents.methods.identity``)
ASKING_COLUMNS = (
    "protocol", "env", "split", "setting", "method", "ask_epsilon", "tau", "episode", "accuracy", "ci_low", "ci_high",
    "questions", "corrections", "interventions", "interventions_ci_low", "interventions_ci_high", "error_rate", "people",
    "loss", "update",
)
ASKING_SUMMARY_COLUMNS = (
    "env", "split", "setting", "method", "ask_epsilon", "tau", "error_rate", "placed_share", "questions",
    "corrections", "interventions", "interventions_ci_low", "interventions_ci_high", "interventions_no_asking",
    "final_accuracy", "final_ci_low", "final_ci_high", "calibration_decisions", "first5_decisions",
    "first5_interventions", "first5_regret", "first5_censored", "loss", "update",
)
#: the early-adaptation span of ``first_corrections``: until the person's k-th correction
FIRST_CORRECTIONS = 5


def asks(row: dict) -> bool:
    """Whether a summary row is of an agent that asks (its ``ask_epsilon`` set), in memory (None) or read back
    from ``asking_summary.csv`` (an empty cell)."""
    value = row.get("ask_epsilon")
    return value is not None and str(value) not in ("", "nan", "None")


def check_epsilons(values: Sequence[float], name: str = "adapt.ask_epsilon") -> list[float]:
    out = []
    for value in values:
        checks.number(value, name, low=0, strict=True, high=1)
        out.append(float(value))
    if len(set(out)) != len(out):
        raise ValueError(f"{name}: expected distinct values, got {out}")
    return out


def calibrate(confidence: torch.Tensor, correct: torch.Tensor, epsilon: float) -> float:
    """tau for a target error rate ``epsilon`` of the placements made (see the module doc); ``inf`` (always
    ask) when no threshold meets it."""
    conf = confidence.flatten().double()
    wrong = (~correct.flatten().bool()).double()
    order = torch.argsort(conf, descending=True, stable=True)
    conf, wrong = conf[order], wrong[order]
    k = torch.arange(1, len(conf) + 1, dtype=torch.float64)
    risk = (wrong.cumsum(0) + 1) / (k + 1)
    last_of_tie = torch.ones(len(conf), dtype=torch.bool)  # a cut between equal confidences is not a threshold
    last_of_tie[:-1] = conf[1:] != conf[:-1]
    ok = ((risk <= epsilon) & last_of_tie).nonzero()
    return float(conf[ok[-1, 0]]) if len(ok) else math.inf


def scored(confidence: torch.Tensor, correct: torch.Tensor, tau: float) -> dict[str, torch.Tensor]:
    """Per person and episode (P, E): questions (confidence below tau), corrections (placed and wrong), their
    sum, and the placements made and how many went wrong."""
    ask = confidence < tau
    wrong_placed = ~ask & ~correct.bool()
    return {"questions": ask.sum(-1).double(), "corrections": wrong_placed.sum(-1).double(),
            "interventions": (ask | wrong_placed).sum(-1).double(), "placed": (~ask).sum(-1).double(),
            "wrong": wrong_placed.sum(-1).double()}


def first_corrections(confidence: torch.Tensor, correct: torch.Tensor, tau: float, warmup: int,
                      k: int = FIRST_CORRECTIONS) -> dict[str, torch.Tensor]:
    """Regret over the first ``k`` corrections, per person (P,): the scored decisions (after ``warmup`` episodes,
    in the order played) up to and including the k-th wrong placement; the interventions within them (k, plus the
    questions asked there); their ratio, the regret per decision against an oracle that knows theta (which never
    needs an intervention); and whether the person gave fewer than k corrections in all (censored: the span is
    every scored decision)."""
    ask = (confidence < tau)[:, warmup:].flatten(1)
    wrong = ~ask & ~correct.bool()[:, warmup:].flatten(1)
    total = wrong.shape[1]
    reached = wrong.cumsum(1) >= k
    censored = ~reached[:, -1] if total else torch.ones(len(wrong), dtype=torch.bool)
    span = torch.where(censored, torch.full_like(censored, total, dtype=torch.long), reached.int().argmax(1) + 1)
    within = torch.arange(total).unsqueeze(0) < span.unsqueeze(1)
    interventions = ((ask | wrong) & within).sum(1).double()
    return {"decisions": span.double(), "interventions": interventions,
            "regret": interventions / span.clamp_min(1).double(), "censored": censored.double()}


def asking_rows(
    env: str, split: str, setting: str, method: str, results: Sequence, labels: Sequence[int], epsilon: float,
    tau: float, protocol: str = "ours",
) -> list[dict]:
    """Per episode: the share of decisions that needed no correction (asked ones are right), questions,
    corrections and interventions per person (mean; 95% CI of interventions over people), and the error rate of
    the placements made, for ``results`` (one :class:`ProtocolResult` per protocol seed, recorded)."""
    parts = [scored(r.confidence, r.correct, tau) for r in results]
    stacked = {k: torch.stack([p[k] for p in parts]).mean(0) for k in parts[0]}  # seeds averaged per person: (P, E)
    n = results[0].confidence.shape[-1]
    rows = []
    for index, label in enumerate(labels):
        right = 1.0 - stacked["corrections"][:, index] / n
        mean, low, high = mean_ci(right)
        inter, inter_low, inter_high = mean_ci(stacked["interventions"][:, index])
        placed = float(stacked["placed"][:, index].sum())
        rows.append({
            "protocol": protocol, "env": env, "split": split, "setting": setting, "method": method,
            "ask_epsilon": epsilon, "tau": tau, "episode": int(label), "accuracy": mean, "ci_low": low, "ci_high": high,
            "questions": float(stacked["questions"][:, index].mean()), "corrections": float(stacked["corrections"][:, index].mean()),
            "interventions": inter, "interventions_ci_low": inter_low, "interventions_ci_high": inter_high,
            "error_rate": float(stacked["wrong"][:, index].sum()) / placed if placed else float("nan"),
            "people": int(right.numel()), "seeds": len(results),
        })
    return rows


def asking_summary(
    env: str, split: str, setting: str, method: str, results: Sequence, warmup: int, epsilon: float | None,
    tau: float | None, calibration_decisions: int, final: int = 5,
) -> dict:
    """Over the scored episodes, per person: interventions in all (mean and 95% CI), questions, corrections,
    and the same agent's interventions without asking; the error rate and share of the placements made; and the
    final accuracy (the last ``final`` episodes, without asking: asking does not change learning). ``epsilon``
    None: the agent never asks (``tau`` is then None too)."""
    no_ask = [scored(r.confidence, r.correct, -math.inf) for r in results]
    ask = no_ask if epsilon is None else [scored(r.confidence, r.correct, tau) for r in results]

    def per_person(parts, key):  # scored episodes summed, seeds averaged: (P,)
        return torch.stack([p[key][:, warmup:].sum(-1) for p in parts]).mean(0)

    inter, low, high = mean_ci(per_person(ask, "interventions"))
    placed, wrong = per_person(ask, "placed").sum(), per_person(ask, "wrong").sum()
    decisions = results[0].confidence[:, warmup:].numel()
    accuracy = torch.stack([r.correct[:, -final:].double().mean((1, 2)) for r in results]).mean(0)
    final_mean, final_low, final_high = mean_ci(accuracy)
    early = [first_corrections(r.confidence, r.correct, -math.inf if epsilon is None else tau, warmup) for r in results]
    first = {key: float(torch.stack([e[key] for e in early]).mean()) for key in early[0]}  # seeds, then people
    return {
        "env": env, "split": split, "setting": setting, "method": method, "ask_epsilon": epsilon,  # None: never asks
        "tau": tau, "error_rate": float(wrong / placed) if placed else float("nan"),
        "placed_share": float(placed) / decisions, "questions": float(per_person(ask, "questions").mean()),
        "corrections": float(per_person(ask, "corrections").mean()), "interventions": inter,
        "interventions_ci_low": low, "interventions_ci_high": high,
        "interventions_no_asking": float(per_person(no_ask, "interventions").mean()),
        "final_accuracy": final_mean, "final_ci_low": final_low, "final_ci_high": final_high,
        "calibration_decisions": calibration_decisions, "first5_decisions": first["decisions"],
        "first5_interventions": first["interventions"], "first5_regret": first["regret"],
        "first5_censored": first["censored"],
    }
