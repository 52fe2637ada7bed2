"""The scale curve's figure and table (``studies.scale_curve``): Table 1 accuracy against training budget."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from . import paper
from .figures import pyplot, save_figure
from .tables import markdown_table

#: the reference rows and how the figure draws them (grey, one line style each)
REFERENCES = {"random": ":", "population_mean": "-.", "mode_oracle": (0, (5, 1))}


def _budgets(rows) -> list[str]:
    return list(dict.fromkeys(r["budget"] for r in rows))


def _model(backbone: str, head: str, loss: str, losses: int) -> str:
    """A curve's model: ``backbone/head``, and its pretraining loss when the study compared several."""
    name = backbone if head == "-" else f"{backbone}/{head}"
    return f"{name} ({loss})" if losses > 1 and loss != "-" else name


def scale_curve_markdown(rows: Sequence[dict]) -> str:
    """One row per (protocol, env, model, loss): ``accuracy_choice`` at every budget and the paper's number."""
    budgets = _budgets(rows)
    losses = len({r.get("loss", "-") for r in rows} - {"-"})
    keys = list(dict.fromkeys((r["protocol"], r["env"], r["backbone"], r["head"], r.get("loss", "-")) for r in rows))
    value = {(r["budget"], r["protocol"], r["env"], r["backbone"], r["head"], r.get("loss", "-")): float(r["accuracy_choice"])
             for r in rows}
    body = []
    for protocol, env, backbone, head, loss in keys:
        theirs = paper.table1(env, backbone, head) if head != "-" else None
        cells = [f"{value[(b, protocol, env, backbone, head, loss)]:.3f}" if (b, protocol, env, backbone, head, loss) in value
                 else "—" for b in budgets]
        body.append([protocol, env, _model(backbone, head, loss, losses), *cells, "" if theirs is None else f"{theirs:.3f}"])
    intro = ("Test people, first episode, `accuracy_choice` (the paper's metric) as the training budget grows; "
             "`mode_oracle` knows each person's mode centre.")
    return "\n".join([intro, "", markdown_table(["protocol", "env", "model", *budgets, "paper"], body)])


def scale_curve_figures(rows: Sequence[dict], out_dir: str | Path) -> dict[str, Path]:
    """``scale_curve_<env>.png``: per protocol a panel; per model a line over the budgets, its paper number as
    a dashed line of its colour; the reference rows in grey."""
    out, out_dir = {}, Path(out_dir)
    budgets = _budgets(rows)
    for env in dict.fromkeys(r["env"] for r in rows):
        protocols = list(dict.fromkeys(r["protocol"] for r in rows if r["env"] == env))
        fig, axes = pyplot().subplots(1, len(protocols), figsize=(5.0 * len(protocols), 3.6), squeeze=False, sharey=True)
        for ax, protocol in zip(axes[0], protocols):
            mine = [r for r in rows if r["env"] == env and r["protocol"] == protocol]
            losses = len({r.get("loss", "-") for r in mine} - {"-"})
            for backbone, head, loss in dict.fromkeys((r["backbone"], r["head"], r.get("loss", "-")) for r in mine):
                line = {r["budget"]: float(r["accuracy_choice"]) for r in mine
                        if (r["backbone"], r["head"], r.get("loss", "-")) == (backbone, head, loss)}
                xs = [i for i, b in enumerate(budgets) if b in line]
                ys = [line[budgets[i]] for i in xs]
                if backbone in REFERENCES:
                    ax.plot(xs, ys, color="0.45", linestyle=REFERENCES[backbone], linewidth=1.2, label=backbone)
                    continue
                drawn = ax.plot(xs, ys, marker="o", label=_model(backbone, head, loss, losses))[0]
                theirs = paper.table1(env, backbone, head)
                if theirs is not None:
                    ax.axhline(theirs, color=drawn.get_color(), linestyle="--", linewidth=0.9)
            ax.set_xticks(range(len(budgets)), budgets)
            ax.set_title(f"{env}, protocol {protocol} (dashed: paper)")
            ax.set_ylabel("accuracy (decisions with a choice)")
            ax.grid(alpha=0.3)
        axes[0][-1].legend(fontsize=7, loc="best")
        fig.tight_layout()
        out[env] = save_figure(fig, out_dir / f"scale_curve_{env}.png")
    return out
