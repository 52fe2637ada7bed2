"""A sweep summary's markdown and figure (the rows come from ``studies.sweep``; nothing here reads a job)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from .figures import _style, pyplot, save_figure
from .tables import _fmt, markdown_table


@dataclass(frozen=True)
class SweepPoint:
    """One candidate of one method in the figure."""

    panel: str  #: "<env> <split> <setting>": one panel each
    method: str  #: a method (adapt.py) or "<backbone>-<head>" (pretrain.py)
    label: str  #: the candidate's swept values, e.g. "adapt.lr=5"
    accuracy: float  #: mean over the candidate's seeds
    chosen: bool  #: the candidate chosen on the eval split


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
    """Accuracy per candidate, one line per method, one panel per env x split x setting; the chosen ones starred."""
    panels = list(dict.fromkeys(p.panel for p in points))
    fig, axes = pyplot().subplots(1, len(panels), figsize=(5.0 * len(panels), 3.8), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        mine = [p for p in points if p.panel == panel]
        ticks = list(dict.fromkeys(p.label for p in mine))
        for method in dict.fromkeys(p.method for p in mine):
            sel = [p for p in mine if p.method == method]
            label, color = _style(method)
            line = ax.plot([ticks.index(p.label) for p in sel], [p.accuracy for p in sel], marker="o", label=label,
                           color=color)[0]
            best = [p for p in sel if p.chosen]
            ax.scatter([ticks.index(p.label) for p in best], [p.accuracy for p in best], marker="*", s=160,
                       color=line.get_color(), zorder=3)
        shown = [t if t != "-" else "no setting swept (seeds only)" for t in ticks]
        many = len(ticks) > 1
        ax.set_xticks(range(len(ticks)), shown, rotation=30 if many else 0, ha="right" if many else "center", fontsize=7)
        ax.set_title(panel)
        ax.set_ylabel("accuracy")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{title}\n(★ chosen on the eval split)")
    fig.tight_layout()
    return save_figure(fig, path)
