"""The report's "Beyond the paper" section: the posterior methods against BLR-HAC, and asking when unsure
(``asking_summary.csv``, ``precision_sweep.csv``; :mod:`blrhac_rl.evaluation.asking`)."""

from __future__ import annotations

from typing import Sequence

from ..evaluation.asking import FIRST_CORRECTIONS, asks
from .tables import markdown_table

#: the summary's numbers averaged over seeds (the other columns are keys or carried)
ASKING_METRICS = ("tau", "error_rate", "placed_share", "questions", "corrections", "interventions",
                  "interventions_ci_low", "interventions_ci_high", "interventions_no_asking", "final_accuracy",
                  "first5_decisions", "first5_interventions", "first5_regret", "first5_censored")


def _f(value, digits=3) -> str:
    try:
        return f"{float(value):.{digits}f}"
    except (TypeError, ValueError):
        return "—"


def fewer_interventions(summary: Sequence[dict], method: str = "blrhac_bayes", baseline: str = "blrhac",
                        setting: str = "stationary") -> list[tuple[str, str, float, float, float]]:
    """Per (env, split): (env, split, method's interventions, the baseline's, the relative reduction), both
    without asking, over the scored episodes per person."""
    plain = {(r["env"], r["split"], r["method"]): float(r["interventions"]) for r in summary
             if r["setting"] == setting and not asks(r)}
    out = []
    for (env, split, m), value in sorted(plain.items()):
        if m == method and (env, split, baseline) in plain:
            base = plain[(env, split, baseline)]
            out.append((env, split, value, base, 1 - value / base if base else float("nan")))
    return out


def asking_against(summary: Sequence[dict], method: str = "blrhac_bayes", baseline: str = "blrhac",
                   setting: str = "stationary") -> list[tuple]:
    """Per (env, split, epsilon), both asking: (env, split, epsilon, method's interventions, its error rate, the
    baseline's interventions, its error rate)."""
    asked = {(r["env"], r["split"], r["method"], float(r["ask_epsilon"])): r for r in summary
             if r["setting"] == setting and asks(r)}
    out = []
    for (env, split, m, eps), r in sorted(asked.items()):
        other = asked.get((env, split, baseline, eps))
        if m == method and other is not None:
            out.append((env, split, eps, float(r["interventions"]), float(r["error_rate"]), float(other["interventions"]),
                        float(other["error_rate"])))
    return out


def error_target_line(summary: Sequence[dict], setting: str = "stationary") -> str:
    """Whether the placements' error rate stayed within its target ε in each asking run (every run listed that
    did not), computed from the rows; empty without asking rows."""
    asked = [r for r in summary if r["setting"] == setting and asks(r) and r.get("error_rate") not in ("", None)]
    if not asked:
        return ""
    over = [r for r in asked if float(r["error_rate"]) > float(r["ask_epsilon"])]
    text = (f"The error rate of the placements made is at most ε in {len(asked) - len(over)} of the {len(asked)} "
            f"asking runs here ({setting})")
    if not over:
        return text + "."
    return text + "; above it in " + ", ".join(
        f"{r['env']} {r['split']} {r['method']} at ε = {float(r['ask_epsilon']):g} ({float(r['error_rate']):.3f})"
        for r in over) + "."


def asking_markdown(summary: Sequence[dict], precision: Sequence[dict], setting: str = "stationary") -> list[str]:
    """The section's lines: the chosen prior precisions, the posterior against BLR-HAC, and the asking table."""
    if not summary and not precision:
        return []
    parts = ["## Beyond the paper: a posterior over θ̂, and asking when unsure", ""]
    chosen = [f"{r['env']} {float(r['bayes_precision']):g}" for r in precision if str(r["chosen"]) == "True"]
    if chosen:
        parts += ["`blrhac_bayes` keeps a diagonal Gaussian over each row of θ̂ (mean: BLR-HAC's warm-started estimate; "
                  "each correction an online Laplace step of the row acted on) and acts on its mean; `blrhac_thompson` "
                  "acts on a sample. Prior precision chosen on the **eval** split (`precision_sweep.csv`): "
                  + ", ".join(chosen) + ".", ""]
    if not summary:
        return parts
    reductions = fewer_interventions(summary, setting=setting)
    if reductions:
        parts += ["Interventions per person over the scored episodes without asking (= corrections), "
                  f"{setting}: `blrhac_bayes` against BLR-HAC (target: ≥ 30% fewer):", "",
                  markdown_table(["env", "split", "blrhac_bayes", "BLR-HAC", "fewer", "≥ 30%?"],
                                 [[e, s, _f(a, 2), _f(b, 2), f"{100 * r:.0f}%", "yes" if r >= 0.3 else "**no**"]
                                  for e, s, a, b, r in reductions]), ""]
    parts += ["**Asking** (`adapt.ask_epsilon`): the agent asks where an object goes when its confidence in its "
              "placement (the posterior predictive probability, or for agents without a posterior the softmax of "
              "θ̂'s row) is below τ, calibrated on the eval split for an error rate ε of the placements it makes. A "
              "question costs one intervention, as a correction does, and teaches the agent what the correction "
              "would have, so asking cannot lower the interventions: each question replaces a placement that would "
              "have cost one with probability 1 − p ≤ 1. What it buys is the error rate of the placements the "
              "person sees, paid for in questions (it pays in interventions only when a wrong placement costs more "
              "than a question). Where the agent errs less than ε anyway, τ falls to its lowest confidences and it "
              "hardly asks.", ""]
    target = error_target_line(summary, setting)
    if target:
        parts += [target, ""]
    same = asking_against(summary, setting=setting)
    if same:
        parts += ["Both asking at the same ε: interventions per person, and the error rate of the placements made "
                  "(test splits; the error target is ε):", "",
                  markdown_table(["env", "split", "ε", "blrhac_bayes", "its error", "BLR-HAC", "its error", "fewer"],
                                 [[e, s, _f(eps, 2), _f(a, 1), _f(ea), _f(b, 1), _f(eb), f"{100 * (1 - a / b):.0f}%"]
                                  for e, s, eps, a, ea, b, eb in same]), ""]
    rows = [r for r in summary if r["setting"] == setting]
    parts += [markdown_table(
        ["env", "split", "method", "ε", "τ", "error of placements", "placed", "questions", "corrections",
         "interventions [95% CI]", "without asking", "final accuracy"],
        [[r["env"], r["split"], r["method"], _f(r["ask_epsilon"], 2) if asks(r) else "never",
          _f(r["tau"]), _f(r["error_rate"]), _f(r["placed_share"]), _f(r["questions"], 1), _f(r["corrections"], 1),
          f"{_f(r['interventions'], 1)} [{_f(r['interventions_ci_low'], 1)}, {_f(r['interventions_ci_high'], 1)}]",
          _f(r["interventions_no_asking"], 1), _f(r["final_accuracy"])] for r in rows]), ""]
    early = [r for r in rows if r.get("first5_decisions") not in (None, "")]
    if early:
        parts += [f"**Regret over the first {FIRST_CORRECTIONS} corrections** (early adaptation, {setting}): per person, "
                  f"the scored decisions up to the {FIRST_CORRECTIONS}th wrong placement (more is better), the "
                  "interventions within them (the corrections plus the questions asked there), and their ratio, the "
                  "regret per decision against an oracle that knows θ; 'censored' is the share of people who gave "
                  f"fewer than {FIRST_CORRECTIONS} corrections in all (their span is every scored decision).", "",
                  markdown_table(["env", "split", "method", "ε", "decisions", "interventions", "regret per decision",
                                  "censored"],
                                 [[r["env"], r["split"], r["method"], _f(r["ask_epsilon"], 2) if asks(r) else "never",
                                   _f(r["first5_decisions"], 1), _f(r["first5_interventions"], 1),
                                   _f(r["first5_regret"]), _f(r["first5_censored"], 2)] for r in early]), ""]
    return parts
