"""Figures in the style of the paper's Figs 3-4: accuracy per episode, one panel per env, 95% CI bands."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

from ..agents.methods import METHODS
from ..evaluation.asking import asks
from ..evaluation.stats import mean_ci
from ..registry import split_spec, spec_name


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend, imported on first use: a recipe that draws nothing (pretraining,
    a torchrun rank) does not pay its 0.4 s import."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as a PNG at ``path`` atomically (a temp file renamed over it) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    fig.savefig(tmp, dpi=dpi)
    pyplot().close(fig)
    os.replace(tmp, path)
    return path


#: the line styles of a method's variants (its own settings, ``blrhac@update=normalised``), in turn
VARIANT_STYLES = ("--", ":", "-.", (0, (5, 1)))


def _style(method: str) -> tuple[str, str | None]:
    """A method's label and colour from the methods registry (unknown names plot under their own name); a
    method with settings of its own is its registered one's colour, labelled with its settings."""
    name, settings = split_spec(method)
    if name in METHODS:
        own = ", ".join(f"{key}={value}" for key, value in settings)
        return METHODS[name].label + (f" ({own})" if own else ""), METHODS[name].color
    return method, None


def _linestyles(methods: Sequence[str]) -> dict[str, object]:
    """Each method's line style: solid, and its variants' each their own dashes."""
    seen: dict[str, int] = {}
    out = {}
    for method in methods:
        if method == spec_name(method):
            out[method] = "-"
        else:
            index = seen.get(spec_name(method), 0)
            seen[spec_name(method)] = index + 1
            out[method] = VARIANT_STYLES[index % len(VARIANT_STYLES)]
    return out


def _group(method: str) -> str:
    """A method's figure group (paper, ablation, extension): a variant of a method is in that method's."""
    return METHODS[method].group if spec_name(method) in METHODS else "extension"


def adaptation_figures(
    rows: Sequence[dict], settings: Sequence[str], out_dir: str | Path, switch_after: int | None = None,
    keep_existing: bool = False,
) -> dict[str, Path]:
    """Per setting: ``adaptation_<setting>.png`` with the paper's methods (and any of them with settings of its
    own, ``blrhac@update=normalised``, dashed in its colour), and, when the rows hold ablations or extensions,
    ``adaptation_<setting>_variants.png`` with them beside BLR-HAC (never mixed into the paper's).
    Rows of the authors' protocol (issue 16) get figures of their own, ``adaptation_<setting>_authors.png``;
    the other protocols' rows (one option alone) are in the CSV only, unless the study ran that protocol alone
    (``protocol=authors_<option>``): then its rows are the main figures, titled with its name.

    ``keep_existing``: a figure already in ``out_dir`` is kept, not drawn again (a single-seed report's figures
    are its adaptation study's, drawn from the same rows: 0.5 s each)."""
    out, out_dir = {}, Path(out_dir)

    def draw(rows, setting, path, **kwargs):
        return path if keep_existing and path.is_file() else adaptation_figure(rows, setting, path, switch_after, **kwargs)

    protocols = list(dict.fromkeys(r.get("protocol") or "ours" for r in rows))
    authors = [r for r in rows if r.get("protocol") == "authors"]
    alone = protocols[0] if len(protocols) == 1 and protocols[0] not in ("ours", "authors") else None
    rows = rows if alone else [r for r in rows if (r.get("protocol") or "ours") == "ours"]
    title = f"under protocol {alone}" if alone else ""
    for setting in settings:
        if authors:
            out[f"{setting}_authors"] = draw(
                authors, setting, out_dir / f"adaptation_{setting}_authors.png", title="under the authors' protocol (issue 16)",
            )
        paper = [r for r in rows if _group(r["method"]) == "paper"]
        if paper:
            out[setting] = draw(paper, setting, out_dir / f"adaptation_{setting}.png", title=title)
        variants = [r for r in rows if _group(r["method"]) != "paper" or r["method"] == "blrhac"]
        if any(_group(r["method"]) != "paper" for r in variants):
            out[f"{setting}_variants"] = draw(
                variants, setting, out_dir / f"adaptation_{setting}_variants.png", title="ablations and extensions beside BLR-HAC",
            )
    return out


def adaptation_figure(
    rows: Sequence[dict], setting: str, path: str | Path, switch_after: int | None = None, title: str = ""
) -> Path:
    """Accuracy vs scored episode (1..E; warm-up episodes <= 0 are left out) for every method; rows = splits
    (eval, test, test_far), columns = envs."""
    rows = [r for r in rows if r["setting"] == setting and int(r["episode"]) >= 1]
    envs = list(dict.fromkeys(r["env"] for r in rows))
    splits = [s for s in ("eval", "test", "test_far") if any(r["split"] == s for r in rows)]
    fig, axes = pyplot().subplots(len(splits), len(envs), figsize=(4.2 * len(envs), 3.2 * len(splits)), squeeze=False, sharey=True)
    for i, split in enumerate(splits):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            methods = list(dict.fromkeys(r["method"] for r in rows if r["env"] == env and r["split"] == split))
            styles = _linestyles(methods)
            for method in methods:
                sel = sorted((r for r in rows if (r["env"], r["split"], r["method"]) == (env, split, method)), key=lambda r: int(r["episode"]))
                x = [int(r["episode"]) for r in sel]
                label, color = _style(method)
                ax.plot(x, [float(r["accuracy"]) for r in sel], label=label, color=color, marker="o", markersize=3,
                        linestyle=styles[method])
                ax.fill_between(x, [float(r["ci_low"]) for r in sel], [float(r["ci_high"]) for r in sel], color=color, alpha=0.2)
            if setting == "nonstationary" and switch_after is not None:
                ax.axvline(switch_after + 0.5, color="black", linestyle="--", linewidth=1)
                ax.text(switch_after + 0.6, 0.02, "switch", fontsize=8)
            ax.set_title(f"{env} — {split}")
            ax.set_xlabel("episode")
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("accuracy")
    axes[0][0].legend(loc="lower right", fontsize=8)
    fig.suptitle(f"Online adaptation, {setting} preferences" + (f"\n{title}" if title else ""))
    fig.tight_layout()
    return save_figure(fig, path)


def participants_figure(curves: Mapping[str, Sequence[Sequence[float]]], path: str | Path, title: str = "") -> Path:
    """The live assistant's people: accuracy per episode, mean and 95% CI over the participants who finished that
    episode (their number under each point), one line per method (or condition) of ``curves``: label -> each
    participant's accuracies in episode order."""
    from matplotlib.ticker import MaxNLocator

    fig, ax = pyplot().subplots(figsize=(6.4, 3.6))
    for name, people in curves.items():
        longest = max((len(p) for p in people), default=0)
        x, mean, low, high, count = [], [], [], [], []
        for k in range(longest):
            values = [p[k] for p in people if len(p) > k]
            m, lo, hi = mean_ci(values)
            x.append(k + 1), mean.append(m), count.append(len(values))
            low.append(m if len(values) < 2 else lo), high.append(m if len(values) < 2 else hi)
        label, color = _style(name)
        ax.plot(x, mean, label=label, color=color, marker="o", markersize=3)
        ax.fill_between(x, low, high, color=color, alpha=0.2)
        for xi, yi, n in zip(x, mean, count):
            ax.annotate(str(n), (xi, yi), textcoords="offset points", xytext=(0, 6), ha="center", fontsize=7)
    if not any(curves.values()):
        ax.text(0.5, 0.5, "no finished episodes yet", ha="center", va="center", transform=ax.transAxes)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("episode")
    ax.set_ylabel("accuracy")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    if any(curves.values()):
        ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title or "Accuracy per episode (mean, 95% CI over participants; n above each point)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


def asking_figure(summary: Sequence[dict], path: str | Path, split: str = "test", setting: str = "stationary") -> Path | None:
    """Per env (columns): interventions per person against the target error rate epsilon (never asking at the
    left), and the error rate of the placements made against epsilon (the diagonal is the target), one line per
    method (``asking_summary.csv`` rows)."""
    rows = [r for r in summary if r["split"] == split and r["setting"] == setting]
    envs = list(dict.fromkeys(r["env"] for r in rows))
    if not envs:
        return None
    fig, axes = pyplot().subplots(2, len(envs), figsize=(4.2 * len(envs), 6.0), squeeze=False)
    for column, env in enumerate(envs):
        top, bottom = axes[0][column], axes[1][column]
        for method in dict.fromkeys(r["method"] for r in rows if r["env"] == env):
            label, color = _style(method)
            mine = [r for r in rows if r["env"] == env and r["method"] == method]
            never = [r for r in mine if not asks(r)]
            asked = sorted((float(r["ask_epsilon"]), r) for r in mine if asks(r))
            xs = [0.0] * bool(never) + [e for e, _ in asked]
            ys = [float(r["interventions"]) for r in never] + [float(r["interventions"]) for _, r in asked]
            top.plot(xs, ys, marker="o", label=label, color=color)
            bottom.plot([e for e, _ in asked], [float(r["error_rate"]) for _, r in asked], marker="o", label=label, color=color)
        top.set_title(f"{env} ({split})")
        top.set_ylabel("interventions per person")
        top.set_xlabel("target error rate ε (0: never asks)")
        limit = max([float(r["ask_epsilon"]) for r in rows if asks(r)] + [0.1])
        bottom.plot([0, limit], [0, limit], color="black", linewidth=0.8, linestyle="--", label="target")
        bottom.set_ylabel("error rate of the placements made")
        bottom.set_xlabel("target error rate ε")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
