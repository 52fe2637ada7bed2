"""Table 1 (zero-shot accuracy) as markdown, laid out like the paper, and the paper's claims checked on it."""

from __future__ import annotations

from typing import Sequence

from ..modules.backbones import BACKBONES, table1_backbones
from ..modules.heads import table1_heads
from . import paper
from .fidelity import OURS, fidelity_markdown, protocols_in, rows_of, whole_protocols
from .headline import headline_markdown
from .seeds import judged
from .tables import markdown_table

#: the theta policies Table 1 shows under the backbones (majority and oracle: housekeep populations only)
REFERENCE_ROWS = ("random", "population_mean", "majority", "oracle")


def _backbones() -> list[str]:
    return BACKBONES.names()


def _linear(linear: bool) -> list[str]:
    """The paper's backbones (the claims are about them) that are (not) linear."""
    return [name for name in table1_backbones() if BACKBONES[name].is_linear == linear]


def _index(rows: Sequence[dict]) -> dict:
    """Rows by (env, backbone, head, split, regime): of a model pretrained with several losses, the first loss's
    (the study's first listed, ``bc`` by default: the paper's), which the claims judge."""
    index = {}
    for r in rows:
        index.setdefault((r["env"], r["backbone"], r["head"], r["split"], r["regime"]), r)
    return index


def losses_in(rows: Sequence[dict]) -> list[str]:
    """The pretraining losses of a table's models, in the order the study listed them (older CSVs have none)."""
    return list(dict.fromkeys(r["loss"] for r in rows if r.get("loss") not in (None, "", "-")))


def first_loss_rows(rows: Sequence[dict]) -> list[dict]:
    """Each model's rows of its first loss only (and the reference rows): Table 1 as the paper has it, whatever
    other losses a study compared (:func:`losses_markdown` shows those)."""
    first = {}
    for r in rows:
        first.setdefault((r.get("protocol") or "ours", r["env"], r["backbone"], r["head"], r["split"], r["regime"]), id(r))
    keep = set(first.values())
    return [r for r in rows if id(r) in keep]


def losses_markdown(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> str:
    """Table 1 per pretraining loss: one row per env x model, the accuracy [95% CI over people] under each
    loss, and each other loss's difference to the first (``—``: a loss that did not train that head)."""
    losses = losses_in(rows)
    cells = {(r["env"], r["backbone"], r["head"], r["loss"]): r for r in rows
             if r["split"] == split and r["regime"] == regime and r.get("loss") not in (None, "", "-")}
    header = ["env", "model", *(f"`{loss}`" for loss in losses), *(f"Δ `{loss}`" for loss in losses[1:])]
    body = []
    for env, backbone, head in dict.fromkeys(key[:3] for key in cells):
        found = [cells.get((env, backbone, head, loss)) for loss in losses]
        text = ["—" if r is None else f"{float(r['accuracy']):.3f} [{float(r['ci_low']):.3f}, {float(r['ci_high']):.3f}]"
                for r in found]
        first = found[0]
        deltas = ["—" if r is None or first is None else f"{float(r['accuracy']) - float(first['accuracy']):+.3f}"
                  for r in found[1:]]
        body.append([env, f"{backbone}/{head}", *text, *deltas])
    return markdown_table(header, body)


def _envs(rows: Sequence[dict]) -> list[str]:
    seen = []
    for r in rows:
        if r["env"] not in seen:
            seen.append(r["env"])
    return seen


def table1_markdown(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> str:
    """Rows = backbones (+ reference rows, the same under both heads), column pairs no-prior / prior per env;
    cells are accuracy [95% CI over people]."""
    idx, envs = _index(rows), _envs(rows)
    heads = table1_heads()
    header = ["model"] + [f"{env} {head.replace('_', '-')}" for env in envs for head in heads]
    body = []
    for backbone in [*_backbones(), *REFERENCE_ROWS]:
        cells = [backbone]
        for env in envs:
            for head in heads:
                r = idx.get((env, backbone, "-" if backbone in REFERENCE_ROWS else head, split, regime))
                cells.append("" if r is None else f"{float(r['accuracy']):.3f} [{float(r['ci_low']):.3f}, {float(r['ci_high']):.3f}]")
        if any(cells[1:]):
            body.append(cells)
    return markdown_table(header, body)


def _acc(idx, env, backbone, head, split="test", regime="zero_shot"):
    r = idx.get((env, backbone, head, split, regime))
    return None if r is None else float(r["accuracy"])


def table1_claims(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> list[tuple[str, bool | None, str]]:
    """(claim, holds?, evidence) for the paper's three zero-shot claims; None when the table lacks the data."""
    idx, envs = _index(rows), _envs(rows)
    out = []

    best_ok, evidence = True, []
    for env in envs:
        scores = {(b, h): _acc(idx, env, b, h, split, regime) for b in _backbones() for h in ("prior", "no_prior")}
        scores = {k: v for k, v in scores.items() if v is not None}
        if ("transformer", "prior") not in scores:
            best_ok = None
            continue
        winner = max(scores, key=scores.get)
        evidence.append(f"{env}: best is {winner[0]}/{winner[1]} ({scores[winner]:.3f}), transformer/prior {scores[('transformer', 'prior')]:.3f}")
        if best_ok is not None:
            best_ok = best_ok and winner == ("transformer", "prior")
    out.append(("The Transformer with the prior head is the best zero-shot model in every env.", best_ok, "; ".join(evidence)))

    prior_ok, gaps, evidence = True, [], []
    for env in envs:
        env_gaps = []
        for b in _backbones():
            p, n = _acc(idx, env, b, "prior", split, regime), _acc(idx, env, b, "no_prior", split, regime)
            if p is None or n is None:
                continue
            env_gaps.append(p - n)
            prior_ok = prior_ok and p > n
        if env_gaps:
            gaps.append(sum(env_gaps) / len(env_gaps))
            evidence.append(f"{env}: mean prior - no_prior = {gaps[-1]:+.3f} (min {min(env_gaps):+.3f})")
    grows = all(b > a for a, b in zip(gaps, gaps[1:])) if len(gaps) > 1 else None
    out.append(("The prior head beats no-prior for every backbone.", prior_ok if gaps else None, "; ".join(evidence)))
    out.append(("The prior-vs-no-prior gap grows with env size.", grows, "gaps in env order: " + ", ".join(f"{g:+.3f}" for g in gaps)))

    nonlin_ok, evidence = True, []
    for env in envs:
        for head in ("prior", "no_prior"):
            lin = [_acc(idx, env, b, head, split, regime) for b in _linear(True)]
            non = [_acc(idx, env, b, head, split, regime) for b in _linear(False)]
            lin, non = [v for v in lin if v is not None], [v for v in non if v is not None]
            if not lin or not non:
                continue
            ok = min(non) > max(lin)
            nonlin_ok = nonlin_ok and ok
            evidence.append(f"{env}/{head}: worst nonlinear {min(non):.3f} vs best linear {max(lin):.3f}")
    out.append(("Nonlinear backbones (MLP, Transformer) beat linear ones.", nonlin_ok if evidence else None, "; ".join(evidence)))
    return out


def paper_markdown(rows: Sequence[dict], split: str = "test", regime: str = "zero_shot") -> str:
    """Ours beside the paper's Table 1: per env, ``ours`` and ``paper`` as no-prior / prior (``accuracy_choice``,
    the paper's metric). Envs the paper does not have show ours only; a backbone neither run nor in the paper
    (``authors_linear`` in a study of the default backbones) has no row."""
    idx, envs = _index(rows), _envs(rows)
    header = ["model"]
    for env in envs:
        header += [f"{env} ours", f"{env} paper"] if any((env, b) in paper.TABLE1 for b in _backbones()) else [f"{env} ours"]
    body, ran = [], {key[:2] for key in idx}
    for backbone in [*_backbones(), *REFERENCE_ROWS]:
        if not any((env, backbone) in ran or (env, backbone) in paper.TABLE1 for env in envs):
            continue
        cells = [backbone]
        for env in envs:
            heads = ["-", "-"] if backbone in REFERENCE_ROWS else ["no_prior", "prior"]
            ours = [idx.get((env, backbone, h, split, regime)) for h in heads]
            text = " / ".join("—" if r is None else f"{float(r['accuracy_choice']):.3f}" for r in ours)
            cells.append(text if backbone not in REFERENCE_ROWS else text.split(" / ")[0])
            if any((env, b) in paper.TABLE1 for b in _backbones()):
                theirs = [paper.table1(env, backbone, h) for h in ("no_prior", "prior")]
                cells.append("" if None in theirs else f"{theirs[0]:.3f} / {theirs[1]:.3f}")
        body.append(cells)
    return markdown_table(header, body)


def claims_over_seeds(per_seed: dict[int, Sequence[dict]]) -> str:
    """The zero-shot claims, each judged in every seed: "holds in k/S seeds" and every seed's evidence."""
    seeds = list(per_seed)
    by_seed = [table1_claims(per_seed[s]) for s in seeds]
    lines = []
    for i, (claim, _, _) in enumerate(by_seed[0]):
        verdict, evidence = judged([(claims[i][1], claims[i][2]) for claims in by_seed], seeds)
        lines.append(f"- **{verdict}** — {claim} {evidence}")
    return "\n".join(lines)


def claims_markdown(claims) -> str:
    verdict = {True: "holds", False: "does not hold", None: "not checkable (missing rows)"}
    return "\n".join(f"- **{verdict[ok]}** — {claim} {evidence}" for claim, ok, evidence in claims)


def zero_shot_markdown(rows: Sequence[dict]) -> str:
    """``zero_shot.md``: the three views of Table 1 and the paper's claims checked on it; a study of one of the
    authors' options (``protocol=authors_<option>``) has no rows of ours, so its own are the tables."""
    present = protocols_in(rows)
    main = OURS if OURS in present or not present else present[0]
    every_protocol, rows = rows, rows_of(rows, main)
    parts = ["# Zero-shot coordination (Table 1)" + ("" if main == OURS else f", protocol `{main}`"), ""]
    for split, regime, title in [
        ("test", "zero_shot", "Test people, first episode (zero-shot)"),
        ("test_far", "zero_shot", "Far-mode people, first episode (zero-shot)"),
        ("test", "with_history", "Test people, last episode with history across episodes"),
    ]:
        parts += [f"## {title}", "", "Accuracy [95% CI over people].", "", table1_markdown(rows, split, regime), ""]
    parts += ["## The paper's claims, checked on the test split (zero-shot)", "", claims_markdown(table1_claims(rows)), ""]
    parts += headline_markdown(every_protocol)
    losses = losses_in(rows)
    if len(losses) > 1:
        parts += ["## Pretraining losses compared", "",
                  f"Every model under each loss the study listed (the tables above: the first, `{losses[0]}`); test people, "
                  "first episode (zero-shot), accuracy [95% CI over people], and each loss's difference to the first.", "",
                  losses_markdown(rows), ""]
    fidelity = fidelity_markdown(every_protocol)
    if fidelity:
        parts += ["## Under the authors' protocol and each of its options (issue 16)", "", fidelity, ""]
    authors = rows_of(whole_protocols(every_protocol), "authors")
    if authors:
        parts += ["## The paper's claims under the authors' protocol", "", claims_markdown(table1_claims(authors)), ""]
    return "\n".join(parts)
