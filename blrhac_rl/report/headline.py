"""The main job's headline: why our Table 1 differs from the paper's, measured in the run itself.

Table 1's Transformer/prior and ShallowLinear/prior cells are scored under ours, under the authors' protocol
(every Table 1 option of theirs: their history padding, their rack, their theta loss; their no-prior mask does
not touch a prior head) and under their history padding alone, beside the paper's numbers. The reading under the
table is computed from those cells: what the padding alone is worth, what their other options add, and whether
their protocol brings the cells to the paper (:func:`headline_reading`; every branch is unit-tested).

``reproduce.py`` trains these models unless ``headline=false`` (:data:`HEADLINE_CELLS` x :data:`HEADLINE_PROTOCOLS`;
their rows are ``zero_shot.csv`` rows whose ``protocol`` column says which).
"""

from __future__ import annotations

from typing import Sequence

from . import paper
from .fidelity import AUTHORS, OURS, protocol_of
from .tables import markdown_table

#: the cells of Table 1 the headline scores under every one of its protocols: (backbone, head)
HEADLINE_CELLS = (("transformer", "prior"), ("shallow_linear", "prior"))
#: their history padding alone (``studies.protocols``: ``authors_history_padding``)
PADDING = "authors_history_padding"
#: the headline's protocols, ours first
HEADLINE_PROTOCOLS = (OURS, AUTHORS, PADDING)
NAMES = {"transformer": "Transformer", "shallow_linear": "ShallowLinear", "prior": "prior"}


def _model(backbone: str, head: str) -> str:
    return f"{NAMES.get(backbone, backbone)}/{NAMES.get(head, head)}"


def headline_cells(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> list[dict]:
    """One dict per headline cell that every headline protocol scored and the paper reports, in env order:
    ``paper`` and, per protocol, ``(accuracy_choice, CI low, CI high)`` (the paper's metric)."""
    found: dict[tuple, dict] = {}
    for r in rows:
        if (r["backbone"], r["head"]) not in HEADLINE_CELLS or (r["split"], r["regime"]) != (split, regime):
            continue
        cell = found.setdefault((r["env"], r["backbone"], r["head"]), {})
        cell[protocol_of(r)] = (float(r["accuracy_choice"]), float(r["choice_ci_low"]), float(r["choice_ci_high"]))
    out = []
    for (env, backbone, head), by_protocol in found.items():
        theirs = paper.table1(env, backbone, head)
        if theirs is None or any(p not in by_protocol for p in HEADLINE_PROTOCOLS):
            continue
        out.append({"env": env, "backbone": backbone, "head": head, "paper": theirs,
                    **{p: by_protocol[p] for p in HEADLINE_PROTOCOLS}})
    order = {cell: i for i, cell in enumerate(HEADLINE_CELLS)}
    envs = list(dict.fromkeys(c["env"] for c in out))
    return sorted(out, key=lambda c: (envs.index(c["env"]), order[(c["backbone"], c["head"])]))


def _within(value: float, cell: tuple[float, float, float]) -> bool:
    return cell[1] <= value <= cell[2]


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values)


def headline_reading(cells: Sequence[dict]) -> list[str]:
    """One line per env, each number from ``cells`` (one env's or several): what their padding alone is worth,
    what their other Table 1 options add on top, and whether their whole protocol brings the cells to the paper."""
    lines = []
    for env in dict.fromkeys(c["env"] for c in cells):
        here = [c for c in cells if c["env"] == env]
        padding = [c[PADDING][0] - c[OURS][0] for c in here]
        rest = [c[AUTHORS][0] - c[PADDING][0] for c in here]
        whole = [c[AUTHORS][0] - c[OURS][0] for c in here]
        gap_ours = _mean([abs(c[OURS][0] - c["paper"]) for c in here])
        gap_authors = _mean([abs(c[AUTHORS][0] - c["paper"]) for c in here])
        each = ", ".join(f"{_model(c['backbone'], c['head'])} {p:+.3f}" for c, p in zip(here, padding))
        line = (f"- **Their history padding shows the model each episode's first answer; worth {_mean(padding):+.2f} "
                f"in {env}** ({each}: at an episode's first decision their window holds that "
                f"decision's own correction). Their rack and θ loss on top: {_mean(rest):+.2f}; their whole protocol: "
                f"{_mean(whole):+.2f}. ")
        inside = {name: sum(_within(c["paper"], c[name]) for c in here) for name in (OURS, AUTHORS)}
        line += (f"The paper's number lies within the 95% CI of the authors' protocol in {inside[AUTHORS]} of "
                 f"{len(here)} cells, of ours in {inside[OURS]}; these cells sit {gap_authors:.3f} from the paper "
                 f"on average under theirs, {gap_ours:.3f} under ours. ")
        mostly = abs(_mean(padding)) > abs(_mean(rest)) and _mean(padding) * _mean(whole) > 0
        by_padding = "most of it" if mostly else "not mostly"
        if inside[OURS] == len(here):
            line += "So here ours already agrees with the paper (within its CI in every cell)."
        elif inside[AUTHORS] == len(here):
            line += ("So here the gap to the paper is the protocol, "
                     + ("and most of it the history padding." if mostly else "but not mostly its history padding."))
        elif gap_authors < gap_ours:
            line += (f"So here their protocol closes {gap_ours - gap_authors:.3f} of the {gap_ours:.3f} average gap, "
                     f"{by_padding} by the history padding; the rest this run does not explain.")
        else:
            line += "So here the authors' protocol does not bring these cells closer to the paper than ours."
        lines.append(line)
    return lines


def headline_markdown(rows: Sequence[dict], interval: str = "95% CI over people") -> list[str]:
    """The headline section's lines (empty when the rows hold no headline cell under every headline protocol)."""
    cells = headline_cells(rows)
    if not cells:
        return []

    def ci(cell):
        return f"{cell[0]:.3f} [{cell[1]:.3f}, {cell[2]:.3f}]"

    body = [[c["env"], _model(c["backbone"], c["head"]), f"{c['paper']:.3f}", ci(c[OURS]), ci(c[AUTHORS]), ci(c[PADDING]),
             f"{c[PADDING][0] - c[OURS][0]:+.3f}"] for c in cells]
    return [
        "## Headline: why our Table 1 differs from the paper's", "",
        "Table 1's prior cells of the Transformer and ShallowLinear, test people, first episode, `accuracy_choice` "
        f"(the paper's metric) [{interval}], under our protocol, under the authors' (read in their code: their "
        "history padding, their rack, their θ loss; `protocol=authors`) and under their history padding alone "
        f"(`{PADDING}`). These models are trained by this run (`zero_shot.csv`, `protocol` column).", "",
        markdown_table(["env", "model", "paper", "ours", "authors' protocol", "their padding alone", "padding − ours"], body),
        "", *headline_reading(cells), "",
        "Each of the authors' options alone, over seeds: `docs/reproduction.md`; the adaptation study under their "
        "protocol: `docs/adaptation.md` (their tables are generated from the evidence committed in `docs/evidence/`).", "",
    ]
