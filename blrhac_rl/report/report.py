"""``report.md``: the tables and figures of a reproduction, with one paragraph per paper claim saying whether
it holds here. Claims are checked from the result tables only, so the report can be rebuilt from the CSVs."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

from .table1 import claims_markdown, table1_claims, table1_markdown
from .tables import markdown_table, write_text

VERDICT = {True: "**Holds here.**", False: "**Does not hold here.**", None: "**Not checkable** (missing rows)."}


def _acc(rows, env, split, setting, method, episode):
    for r in rows:
        if (r["env"], r["split"], r["setting"], r["method"], int(r["episode"])) == (env, split, setting, method, episode):
            return float(r["accuracy"])
    return None


def _envs(rows) -> list[str]:
    return list(dict.fromkeys(r["env"] for r in rows))


def start_claim(rows: Sequence[dict], split: str = "test") -> tuple[bool | None, str]:
    """BLR-HAC and the Online Transformer start above Linear, and the gap grows with env size."""
    gaps, lines, ok = [], [], True
    for env in _envs(rows):
        lin = _acc(rows, env, split, "stationary", "linear", 1)
        bl = _acc(rows, env, split, "stationary", "blrhac", 1)
        ot = _acc(rows, env, split, "stationary", "online_transformer", 1)
        if None in (lin, bl, ot):
            return None, "needs linear, blrhac and online_transformer stationary rows"
        ok = ok and bl > lin and ot > lin
        gaps.append(min(bl, ot) - lin)
        lines.append(f"{env}: episode 1 accuracy Linear {lin:.3f}, BLR-HAC {bl:.3f}, Online Transformer {ot:.3f}")
    grows = all(b > a for a, b in zip(gaps, gaps[1:])) if len(gaps) > 1 else None
    text = "; ".join(lines)
    if len(gaps) > 1:
        text += f". Gap (smaller of the two minus Linear) per env: {', '.join(f'{g:+.3f}' for g in gaps)}"
        text += " — grows with env size." if grows else " — does not grow monotonically with env size."
        ok = ok and bool(grows)
    else:
        text += ". (The growth with env size needs more than one env: run env=all.)"
    return ok, text


def tracking_claim(rows: Sequence[dict], compute: Sequence[dict], split: str = "test", tolerance: float = 0.05):
    """BLR-HAC tracks the Online Transformer (mean |difference| <= tolerance) at a tiny fraction of the
    update compute."""
    lines, ok = [], True
    for env in _envs(rows):
        diffs = []
        for episode in range(1, 1 + max(int(r["episode"]) for r in rows)):
            bl = _acc(rows, env, split, "stationary", "blrhac", episode)
            ot = _acc(rows, env, split, "stationary", "online_transformer", episode)
            if bl is None or ot is None:
                return None, "needs blrhac and online_transformer stationary rows"
            diffs.append(bl - ot)
        mean_abs = sum(abs(d) for d in diffs) / len(diffs)
        c = {r["method"]: r for r in compute if r["env"] == env}
        if "blrhac" not in c or "online_transformer" not in c:
            return None, "needs compute rows of blrhac and online_transformer"
        lat_ratio = float(c["online_transformer"]["latency_update_us"]) / max(float(c["blrhac"]["latency_update_us"]), 1e-9)
        flops_ot = float(c["online_transformer"]["flops_update"])
        flops_bl = float(c["blrhac"]["flops_update_dense"])
        ok = ok and mean_abs <= tolerance and lat_ratio > 10
        lines.append(
            f"{env}: mean |BLR-HAC − Online Transformer| accuracy over episodes {mean_abs:.3f} "
            f"(mean signed {sum(diffs) / len(diffs):+.3f}); update cost {flops_ot:,.0f} matmul FLOPs vs "
            f"{flops_bl:,.0f} dense elementwise FLOPs, latency ratio {lat_ratio:,.0f}×"
        )
    return ok, "; ".join(lines) + f" (tracking means a mean gap ≤ {tolerance})."


def switch_claim(summary: Sequence[dict], split: str = "test") -> tuple[bool | None, str]:
    """At the switch BLR-HAC drops least."""
    lines, ok = [], True
    for env in list(dict.fromkeys(r["env"] for r in summary)):
        drops = {r["method"]: float(r["drop"]) for r in summary if r["env"] == env and r["split"] == split}
        if "blrhac" not in drops or len(drops) < 2:
            return None, "needs nonstationary rows of blrhac and another method"
        least = min(drops, key=drops.get)
        ok = ok and least == "blrhac"
        lines.append(f"{env}: drop episode 10→11 " + ", ".join(f"{m} {d:+.3f}" for m, d in drops.items()))
    if not lines:
        return None, "no nonstationary rows"
    return ok, "; ".join(lines)


def _fmt(value) -> str:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if math.isnan(v) else f"{v:.3f}"


def _count(value) -> str:
    """FLOPs and microseconds: whole numbers with thousands separators."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "—" if math.isnan(v) else f"{v:,.0f}"


def write_report(
    out_dir: str | Path,
    zero_shot: Sequence[dict],
    adaptation: Sequence[dict],
    summary: Sequence[dict],
    compute: Sequence[dict],
    header: str = "",
) -> Path:
    out_dir = Path(out_dir)
    parts = ["# BLR-HAC reproduction report", "", header, ""]
    parts += ["## Zero-shot coordination (Table 1)", "", "Test people, first episode, accuracy [95% CI over people]:", "",
              table1_markdown(zero_shot, "test", "zero_shot"), "", "Far-mode people (`test_far`), first episode:", "",
              table1_markdown(zero_shot, "test_far", "zero_shot"), "", "Full table: `zero_shot.csv`, `zero_shot.md`.", ""]
    parts += ["### Claims", "", claims_markdown(table1_claims(zero_shot)), ""]
    parts += ["## Online adaptation (Figs 3–4)", ""]
    for png in ("adaptation_stationary.png", "adaptation_nonstationary.png"):
        if (out_dir / png).is_file():
            parts += [f"![{png}]({png})", ""]
    if summary:
        parts += ["Switch (nonstationary): accuracy at episode 10, 11 and 20.", "",
                  markdown_table(["env", "split", "method", "ep 10", "ep 11", "drop", "ep 20", "recovery"],
                                 [[r["env"], r["split"], r["method"], _fmt(r["before_switch"]), _fmt(r["after_switch"]),
                                   _fmt(r["drop"]), _fmt(r["final"]), _fmt(r["recovery"])] for r in summary]), ""]
    parts += ["## Compute per decision and per update (batch 1, CPU)", "",
              "FLOPs from `torch.utils.flop_counter.FlopCounterMode` (the paper used FVCore; both count matmuls only, "
              "so the bilinear update counts 0 there — `analytic` and `dense` count its elementwise work).", "",
              markdown_table(["env", "method", "FLOPs/decision", "FLOPs/update", "analytic", "dense", "µs/decision (p50)", "µs/update (p50)", "µs/update (p99)"],
                             [[r["env"], r["method"], _count(r["flops_decision"]), _count(r["flops_update"]),
                               _count(r["flops_update_analytic"]), _count(r["flops_update_dense"]),
                               _count(r["latency_decision_us"]), _count(r["latency_update_us"]),
                               _count(r["latency_update_p99_us"])] for r in compute]), ""]
    parts += ["## The paper's adaptation claims", ""]
    for title, (ok, text) in [
        ("BLR-HAC and the Online Transformer start above Linear, and the gap grows with env size.", start_claim(adaptation)),
        ("BLR-HAC tracks the Online Transformer over 20 episodes at a tiny fraction of the update compute.", tracking_claim(adaptation, compute)),
        ("At the switch BLR-HAC drops least.", switch_claim(summary)),
    ]:
        parts += [f"**{title}** {VERDICT[ok]} {text}", ""]
    return write_text(out_dir / "report.md", "\n".join(parts))
