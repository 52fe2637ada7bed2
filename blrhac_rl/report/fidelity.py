"""Table 1 under ours and the authors' protocol, and each of their options alone (issue 16): where each gap to
the paper comes from.

Rows carry a ``protocol`` column (``studies.protocols``); a CSV written before it existed is ours throughout.
For every cell the paper reports, the table gives the paper's number, ours under every protocol (the paper's
metric, ``accuracy_choice``, with its CI) and a plain verdict: whether the paper lies within the CI of ours or of
the authors' protocol, and which single option moves ours the most.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

from . import paper
from .tables import markdown_table

OURS = "ours"
AUTHORS = "authors"


def protocol_of(row: dict) -> str:
    return row.get("protocol") or OURS


def rows_of(rows: Sequence[dict], protocol: str = OURS) -> list[dict]:
    """The rows of one protocol (older CSVs without the column are ours)."""
    return [r for r in rows if protocol_of(r) == protocol]


def protocols_in(rows: Sequence[dict]) -> list[str]:
    return list(dict.fromkeys(protocol_of(r) for r in rows))


def _models(rows: Sequence[dict], protocol: str) -> set[tuple]:
    return {(r["env"], r["backbone"], r["head"]) for r in rows if protocol_of(r) == protocol and r["head"] != "-"}


def partial_protocols(rows: Sequence[dict]) -> list[str]:
    """The protocols that scored only some of the models ours scored (the main job's headline cells): their rows
    are the headline's, not a Table 1 of their own, so the tables and claims of a whole protocol leave them out."""
    ours = _models(rows, OURS)
    return [p for p in protocols_in(rows) if p != OURS and ours and _models(rows, p) < ours]


def whole_protocols(rows: Sequence[dict]) -> list[dict]:
    """``rows`` without those of :func:`partial_protocols`."""
    partial = set(partial_protocols(rows))
    return [r for r in rows if protocol_of(r) not in partial]


def _cell(rows, protocol, env, backbone, head, split, regime):
    for r in rows:
        if (protocol_of(r), r["env"], r["backbone"], r["head"], r["split"], r["regime"]) == (
            protocol, env, backbone, head, split, regime
        ):
            return float(r["accuracy_choice"]), float(r["choice_ci_low"]), float(r["choice_ci_high"])
    return None


def _within(value: float, cell) -> bool:
    return cell is not None and cell[1] <= value <= cell[2]


def attribution(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> list[dict]:
    """One dict per (env, backbone, head) the paper reports and ours has: the paper, each protocol's
    (mean, low, high), the verdict and the option that moves ours the most."""
    protocols = protocols_in(rows)
    options = [p for p in protocols if p not in (OURS, AUTHORS)]
    cells = list(dict.fromkeys((r["env"], r["backbone"], r["head"]) for r in rows if r["head"] != "-"))
    out = []
    for env, backbone, head in cells:
        theirs = paper.table1(env, backbone, head)
        ours = _cell(rows, OURS, env, backbone, head, split, regime)
        if theirs is None or ours is None:
            continue
        by_protocol = {p: _cell(rows, p, env, backbone, head, split, regime) for p in protocols}
        authors = by_protocol.get(AUTHORS)
        if _within(theirs, ours):
            verdict = "the paper is within ours' CI"
        elif _within(theirs, authors):
            verdict = "the paper is within the CI of ours with the authors' protocol"
        else:
            verdict = "the paper is within neither CI"
        moves = {p: by_protocol[p][0] - ours[0] for p in options if by_protocol.get(p) is not None}
        largest = max(moves, key=lambda p: abs(moves[p])) if moves else None
        out.append({
            "env": env, "backbone": backbone, "head": head, "paper": theirs, "cells": by_protocol,
            "verdict": verdict, "largest": largest, "moves": moves,
        })
    return out


def fidelity_markdown(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> str:
    """The table and one line per cell (empty when the rows hold ours only; a protocol that scored only the
    headline's cells is the headline's, :func:`partial_protocols`)."""
    rows = whole_protocols(rows)
    protocols = protocols_in(rows)
    if protocols == [OURS]:
        return ""
    found = attribution(rows, split, regime)
    header = ["env", "model", "paper", *protocols, "verdict", "largest single option"]
    body = []
    for a in found:
        cells = [
            "—" if a["cells"].get(p) is None else f"{a['cells'][p][0]:.3f} [{a['cells'][p][1]:.3f}, {a['cells'][p][2]:.3f}]"
            for p in protocols
        ]
        largest = "—" if a["largest"] is None else f"{a['largest']} ({a['moves'][a['largest']]:+.3f})"
        body.append([a["env"], f"{a['backbone']}/{a['head']}", f"{a['paper']:.3f}", *cells, a["verdict"], largest])
    lines = [
        f"`accuracy_choice` on `{split}`, `{regime}` (the paper's metric), mean [95% CI]; one column per protocol "
        "(`ours`, `authors` = every option of theirs, `authors_<option>` = that option alone on top of ours). "
        "\"largest single option\": the option that moves ours the most, and by how much.",
        "",
        markdown_table(header, body),
    ]
    return "\n".join(lines)


def switch_attribution_markdown(switch: Sequence[dict], split: str = "test") -> str:
    """The drop at the switch of each of the paper's methods under every protocol (``adaptation_switch.csv``, mean
    over seeds): one column per protocol, so each option's share of a gap is read along a row, and how people
    switched under ours and the authors' (one partner; the authors' blocks: every change of person in a block).
    Empty when the rows hold ours only."""
    protocols = protocols_in(switch)
    if protocols == [OURS]:
        return ""
    cell = {(protocol_of(r), r["env"], r["method"]): r for r in switch if r["split"] == split}
    body = []
    for env, method in dict.fromkeys((r["env"], r["method"]) for r in switch if r["split"] == split):
        if any((p, env, method) not in cell for p in protocols):
            continue  # an ablation: ours only
        drops = [f"{float(cell[(p, env, method)]['drop']):+.3f}" for p in protocols]
        theirs = cell.get((AUTHORS, env, method), {}).get("drop_authors")
        scored = "—" if theirs in ("", None) else f"{float(theirs):+.3f}"
        how = " / ".join(cell[(p, env, method)].get("switch") or "?" for p in (OURS, AUTHORS) if p in protocols)
        body.append([env, method, *drops, scored, how])
    return "\n".join([
        f"Drop at the switch (accuracy at the last episode before it minus the first after it, `{split}`), one column "
        "per protocol; `authors, their score`: the authors' protocol scored as their evaluators score "
        "(`accuracy_authors`: BLR-HAC and Linear by their rolling window, issue 16 fact 5); the last column says how "
        "people switched under ours / the authors' (a random other person, or every change of person inside the "
        "authors' blocks).", "",
        markdown_table(["env", "method", *protocols, "authors, their score", "switch (ours / authors)"], body),
    ])


def stationary_attribution_markdown(adaptation: Sequence[dict], split: str = "test") -> str:
    """The stationary curves of the paper's methods under every protocol (``adaptation.csv``, mean over seeds):
    per env and method, one column per protocol holding the first scored episode's accuracy and the mean over the
    scored episodes, so each option's share of a gap in Fig. 3 is read along a row. Empty when the rows hold ours
    only."""
    curves: dict[tuple, dict[int, float]] = {}
    for r in adaptation:
        if r["setting"] == "stationary" and r["split"] == split and int(r["episode"]) >= 1:
            curves.setdefault((protocol_of(r), r["env"], r["method"]), {})[int(r["episode"])] = float(r["accuracy"])
    protocols = list(dict.fromkeys(p for p, _, _ in curves))
    if protocols == [OURS]:
        return ""
    body = []
    for env, method in dict.fromkeys((e, m) for _, e, m in curves):
        if any((p, env, method) not in curves for p in protocols):
            continue  # an ablation: ours only
        cells = []
        for p in protocols:
            curve = curves[(p, env, method)]
            cells.append(f"{curve[min(curve)]:.3f} / {sum(curve.values()) / len(curve):.3f}")
        body.append([env, method, *cells])
    return "\n".join([
        f"Stationary curves (Fig. 3), `{split}`: the first scored episode's accuracy / the mean over the scored "
        "episodes, one column per protocol (their per-step θ̂, `authors_theta_index`, and their pairs, "
        "`authors_stationary_schedule`, change only these curves).", "",
        markdown_table(["env", "method", *protocols], body),
    ])


def authors_switch_markdown(evidence: Sequence[dict], switch: Sequence[dict]) -> list[str]:
    """One line per env: the drop at the switch of BLR-HAC and Linear under ours and each of the authors'
    switching settings (``evidence_authors_switch.csv``, mean over seeds), beside the Online Transformer's
    (ours)."""
    lines = []
    for env in dict.fromkeys(r["env"] for r in evidence):
        parts = []
        for method in ("blrhac", "linear"):
            drops = {}
            for r in evidence:
                if r["env"] == env and r["method"] == method:
                    drops.setdefault(r["protocol"], []).append(float(r["drop"]))
            text = ", ".join(f"{name} {sum(v) / len(v):.3f}" for name, v in drops.items())
            parts.append(f"{'BLR-HAC' if method == 'blrhac' else 'Linear'}: {text}")
        ot = [float(r["drop"]) for r in rows_of(switch) if r["env"] == env and r["method"] == "online_transformer"
              and r["split"] == "test"]
        if ot:
            parts.append(f"Online Transformer (ours): {sum(ot) / len(ot):.3f}")
        lines.append(f"- {env}, test: drop at the switch — " + "; ".join(parts) + ".")
    return lines


#: the protocols whose Online Transformer reads each episode's first label (fact 1), after ours
FIRST_LABEL_PROTOCOLS = (OURS, "authors_history_padding", AUTHORS)


def first_label_markdown(
    adaptation: Sequence[dict], decisions: Mapping[str, int], switch_after: int = 10, split: str = "test"
) -> str:
    """Fact 1 in the adaptation study: under the authors' padding (``authors_history_padding``, ``authors``) psi's
    window of an episode's first decision holds its label, which the Online Transformer reads wherever it runs psi.
    Per protocol, env (``decisions``: N per env; an env without it is left out) and setting: its mean over the
    scored episodes, its first decisions' accuracy (``accuracy_first``), its drop at the switch, and as a ceiling
    both with every first decision right (``accuracy + (1 - accuracy_first) / N``). Empty without
    ``accuracy_first`` rows."""
    body = []
    for protocol in FIRST_LABEL_PROTOCOLS:
        for env in (e for e in dict.fromkeys(r["env"] for r in adaptation) if e in decisions):
            n = decisions[env]
            for setting in ("stationary", "nonstationary"):
                curve = {int(r["episode"]): (float(r["accuracy"]), float(r["accuracy_first"])) for r in adaptation
                         if (protocol_of(r), r["env"], r["split"], r["setting"], r["method"]) ==
                         (protocol, env, split, setting, "online_transformer")
                         and int(r["episode"]) >= 1 and r.get("accuracy_first") not in ("", None)}
                if not curve or any(math.isnan(first) for _, first in curve.values()):
                    continue
                leaked = {e: acc + (1 - first) / n for e, (acc, first) in curve.items()}
                mean = sum(acc for acc, _ in curve.values()) / len(curve)
                first = sum(f for _, f in curve.values()) / len(curve)
                drop = bound = "—"
                if setting == "nonstationary" and {switch_after, switch_after + 1} <= set(curve):
                    drop = f"{curve[switch_after][0] - curve[switch_after + 1][0]:+.3f}"
                    bound = f"{leaked[switch_after] - leaked[switch_after + 1]:+.3f}"
                body.append([protocol, env, setting, f"{mean:.3f}", f"{first:.3f}",
                             f"{sum(leaked.values()) / len(leaked):.3f}", drop, bound])
    if not body:
        return ""
    return "\n".join([
        "The Online Transformer and each episode's first label (fact 1: the authors' windows hold it; ours runs psi "
        "at every decision, theirs, under `authors` (fact 10), at the first episode's decisions and on its buffered "
        "decisions after each fine-tuning). Under `authors_history_padding` and `authors` its psi is trained with "
        "their padding and played so: the simulated person's correction, drawn before the agent acts, is in psi's "
        f"window of each episode's first decision. Its `{split}` mean over the scored episodes, how often its first decisions are "
        "right, its drop at the switch, and as a ceiling both with every first decision right "
        "(`accuracy + (1 - accuracy_first) / N`).", "",
        markdown_table(["protocol", "env", "setting", "mean", "first decisions right", "mean, every first right", "drop",
                        "drop, every first right"], body),
    ])
