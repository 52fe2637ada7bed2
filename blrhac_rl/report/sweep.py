"""A sweep summary's markdown and figure (the rows come from ``studies.sweep``; nothing here reads a job)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .figures import _style, pyplot, save_figure
from .tables import _fmt, markdown_table


@dataclass(frozen=True)
class SweepPoint:
    """One candidate of one method in the figure."""

    row: str  #: "<env> <setting>": one row of panels each, sharing its y-range
    column: str  #: the split: one panel of the row each
    method: str  #: a method (adapt.py) or "<backbone>-<head>" (pretrain.py), with its loss or rule where not the default
    label: str  #: the candidate's swept values, e.g. "adapt.lr=5"
    accuracy: float  #: mean over the candidate's seeds
    chosen: bool  #: the candidate chosen on the eval split
    low: float = float("nan")  #: the 95% CI over its seeds (nan with one seed)
    high: float = float("nan")


def sweep_markdown(name: str, recipe: str, parameters: Sequence[str], rows: Sequence[dict], columns: Sequence[str],
                   chosen: Sequence[dict], unfinished: Sequence[str]) -> str:
    """``summary.md``: what was swept, the choice per method on the eval split, every job's rows."""
    jobs = len({r["job"] for r in rows})
    lines = [f"# Sweep {name}", "", f"{jobs} finished jobs of `recipes/{recipe}.py`; swept: "
             + (", ".join(f"`{p}`" for p in parameters) or "nothing") + ".", ""]
    if unfinished:
        lines += [f"Not finished (no results yet): {', '.join(f'`{u}`' for u in unfinished)}.", ""]
    lines += ["## Chosen on the eval split", ""]
    if chosen:
        lines += ["Per method, the setting with the highest mean eval accuracy (mean over seeds; ties go to the "
                  "larger value).", ""]
        lines.append(markdown_table(
            ["env", "setting", "method", "chosen", "eval accuracy", "seeds", "candidates"],
            [[c["env"], c["setting"], c["method"], ", ".join(f"{k}={_fmt(v)}" for k, v in c["chosen"].items()) or "-",
              _fmt(c["accuracy"]), c["seeds"], c["candidates"]] for c in chosen],
        ))
    else:
        lines.append("No job ran the eval split, so nothing is chosen (choices are made on eval, never on a test "
                     "split: run adapt.py with `adapt.splits=[eval]`, e.g. `+sweep=paper`).")
    lines += ["", "## Every job", "", markdown_table(list(columns), [[_fmt(r[c]) for c in columns] for r in rows]), ""]
    return "\n".join(lines)


def sweep_figure(points: Sequence[SweepPoint], path: str | Path, title: str) -> Path:
    """``summary.png``: :func:`sweep_axes`, written atomically."""
    return save_figure(sweep_axes(points, title), path)


def sweep_axes(points: Sequence[SweepPoint], title: str):
    """Accuracy per candidate, one line per method with its 95% CI over seeds (bars, where there are several),
    one row of panels per env x setting sharing one y-range (so a gap of 0.002 looks like one), a panel per
    split; the chosen ones starred. Returns the matplotlib figure."""
    rows = list(dict.fromkeys(p.row for p in points))
    columns = list(dict.fromkeys(p.column for p in points))
    fig, axes = pyplot().subplots(len(rows), len(columns), figsize=(5.0 * len(columns), 3.8 * len(rows)), squeeze=False,
                                  sharey="row")
    for i, row in enumerate(rows):
        for j, column in enumerate(columns):
            ax, mine = axes[i][j], [p for p in points if (p.row, p.column) == (row, column)]
            if not mine:
                ax.set_visible(False)
                continue
            ticks = list(dict.fromkeys(p.label for p in mine))
            for method in dict.fromkeys(p.method for p in mine):
                sel = [p for p in mine if p.method == method]
                label, color = _style(method)
                x = [ticks.index(p.label) for p in sel]
                line = ax.plot(x, [p.accuracy for p in sel], marker="o", label=label, color=color)[0]
                bars = [(xi, p) for xi, p in zip(x, sel) if math.isfinite(p.low)]
                if bars:
                    ax.errorbar([xi for xi, _ in bars], [p.accuracy for _, p in bars], capsize=3, linestyle="none",
                                yerr=[[p.accuracy - p.low for _, p in bars], [p.high - p.accuracy for _, p in bars]],
                                color=line.get_color())
                best = [p for p in sel if p.chosen]
                ax.scatter([ticks.index(p.label) for p in best], [p.accuracy for p in best], marker="*", s=160,
                           color=line.get_color(), zorder=3)
            shown = [t if t != "-" else "no setting swept (seeds only)" for t in ticks]
            many = len(ticks) > 1
            ax.set_xticks(range(len(ticks)), shown, rotation=30 if many else 0, ha="right" if many else "center", fontsize=7)
            ax.set_title(f"{row} — {column}")
            ax.set_ylabel("accuracy")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle(f"{title}\n(★ chosen on the eval split; bars: 95% CI over seeds; one y-range per row)")
    fig.tight_layout()
    return fig
