"""The docs' result tables and figures, generated from evidence committed in the repository (issue 40).

No result in the README or ``docs/`` is typed by hand. A run's own CSV files are copied verbatim into
``docs/evidence/<name>/`` beside a ``source.json`` (the command, the commit it ran at, the date, the machine's
load and notes, and each file's sha256); a page holds each generated table between two markers,

    <!-- docs-table: NAME -->
    ...
    <!-- /docs-table: NAME -->

and ``python recipes/docs_tables.py`` rewrites every block (and every registered figure) from its generator;
``--check`` rewrites nothing and fails where a page or a figure disagrees with its evidence.

One registry each: :data:`DOCS_TABLES` (name -> :class:`DocsTable`) and :data:`DOCS_FIGURES` (name ->
:class:`DocsFigure`). To add a table: commit its evidence (``recipes/docs_tables.py --add-evidence``), register
a generator here (a function of the loaded :class:`Evidence`, returning markdown), and put the two markers in
a page. Generators read columns by name, so a CSV may carry columns they do not know; rows a generator cannot
tell apart (an extra identity column, e.g. a loss, that varies under its key) are refused by :func:`index`,
never averaged together.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import textwrap
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Callable, Iterable, Mapping, Sequence

from matplotlib.ticker import MaxNLocator
from PIL import Image

from ..errors import ConfigError
from ..evaluation.stats import mean_ci
from ..jsonio import write_json
from ..registry import Registry, spec_name
from . import paper
from .fidelity import AUTHORS, OURS, protocol_of, rows_of
from .housekeep import section_blocks
from .scale_curve import scale_curve_markdown
from .report import ADAPT_KEY, ZERO_SHOT_KEY, results_from_files, start_claim, switch_claim, tracking_claim
from .seeds import INTERVALS
from .seeds import over_seeds as seeds_over
from .figures import _style, pyplot
from .table1 import REFERENCE_ROWS
from .tables import markdown_table, read_csv, write_text

#: where evidence lives, relative to the repository root
EVIDENCE_DIR = Path("docs") / "evidence"
#: what every source.json must say (``files``: file name -> sha256, written by :func:`add_evidence`)
SOURCE_FIELDS = ("command", "commit", "date", "files")
#: the pages that may hold generated blocks, relative to the root (every markdown page of docs/ too)
PAGES = ("README.md",)
BLOCK = re.compile(
    r"(<!-- docs-table: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- /docs-table: (?P=name) -->)", re.S
)
OPENING = re.compile(r"<!-- (/?)docs-table: ([\w.-]+) -->")
#: the PNG text field a generated figure records its data's digest in
DIGEST_KEY = "blrhac-docs-digest"
#: generated prose is folded at this width (the README's lines stay under 200 characters)
WRAP = 116


@dataclass(frozen=True)
class Evidence:
    """One committed run: its ``source.json`` and its CSV files (name -> rows); or, merged by :func:`merge`, the
    runs of one seed (``parts``), whose rows of each file are concatenated."""

    name: str
    source: dict
    tables: Mapping[str, list[dict]]
    parts: tuple["Evidence", ...] = ()

    def runs(self) -> tuple["Evidence", ...]:
        return self.parts or (self,)

    def rows(self, file: str) -> list[dict]:
        if file not in self.tables:
            raise ConfigError(f"{EVIDENCE_DIR / self.name}: no {file} (it holds {sorted(self.tables)})")
        return self.tables[file]


#: what a generator reads: evidence folder names, one per seed, or a tuple of names for a seed made of several runs
#: (e.g. ``protocol=ours`` and ``protocol=authors``), merged into one :class:`Evidence`
EvidenceSpec = tuple["str | tuple[str, ...]", ...]


@dataclass(frozen=True)
class DocsTable:
    """A generated table: the evidence it reads and ``render(evidence) -> markdown``."""

    evidence: EvidenceSpec
    render: Callable[[Sequence[Evidence]], str]


@dataclass(frozen=True)
class DocsFigure:
    """A generated PNG at ``path`` (relative to the root): ``data(evidence)`` is what it shows (JSON-able, its
    digest is stored in the PNG) and ``draw(data, path)`` draws it."""

    evidence: EvidenceSpec
    path: str
    data: Callable[[Sequence[Evidence]], dict]
    draw: Callable[[dict, Path], None]


DOCS_TABLES: Registry[DocsTable] = Registry("docs table")
DOCS_FIGURES: Registry[DocsFigure] = Registry("docs figure")


# --- evidence -----------------------------------------------------------------------------------------------------

def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_evidence(root: str | Path, name: str) -> Evidence:
    """``docs/evidence/<name>/``, checked: a complete source.json, every file it lists present with its sha256
    (a file edited by hand is refused), and no CSV it does not list."""
    folder = Path(root) / EVIDENCE_DIR / name
    where = EVIDENCE_DIR / name
    source_path = folder / "source.json"
    if not source_path.is_file():
        raise ConfigError(f"{where}/source.json: missing (every evidence folder says what made it)")
    try:
        source = json.loads(source_path.read_text())
    except json.JSONDecodeError as err:
        raise ConfigError(f"{where}/source.json: not JSON ({err})") from None
    missing = [f for f in SOURCE_FIELDS if not source.get(f)]
    if missing:
        raise ConfigError(f"{where}/source.json: expected the fields {list(SOURCE_FIELDS)}; missing {missing}")
    if not re.fullmatch(r"[0-9a-f]{40}", str(source["commit"])):
        raise ConfigError(f"{where}/source.json: commit: expected 40 hex digits, got {source['commit']!r}")
    if not (source.get("load") or source.get("notes")):
        raise ConfigError(f"{where}/source.json: expected the machine's load or notes on how it ran")
    tables = {}
    for file, digest in source["files"].items():
        path = folder / file
        if not path.is_file():
            raise ConfigError(f"{where}/{file}: listed in source.json but missing")
        if sha256(path) != digest:
            raise ConfigError(f"{where}/{file}: its sha256 differs from source.json's: evidence is the run's file, "
                              "copied verbatim (add a new run with recipes/docs_tables.py --add-evidence)")
        tables[file] = read_csv(path) if file.endswith(".csv") else []
    unlisted = sorted(p.name for p in folder.glob("*.csv") if p.name not in source["files"])
    if unlisted:
        raise ConfigError(f"{where}: {unlisted} are not listed in source.json")
    return Evidence(name, source, tables)


def add_evidence(
    root: str | Path, name: str, run_dir: str | Path, files: Sequence[str], command: str, commit: str,
    load: str = "", notes: str = "", date: str | None = None, wall_s: float | None = None,
) -> Path:
    """Copy ``files`` of ``run_dir`` verbatim into a new ``docs/evidence/<name>/`` with its source.json.
    An existing folder is never overwritten."""
    folder = Path(root) / EVIDENCE_DIR / name
    if not re.fullmatch(r"[a-z0-9][a-z0-9._-]*", name):
        raise ConfigError(f"--add-evidence: expected a lower-case folder name (letters, digits, . _ -), got {name!r}")
    if folder.exists():
        raise ConfigError(f"{EVIDENCE_DIR / name}: exists; evidence is never overwritten (choose another name)")
    sources = [Path(run_dir) / f for f in files]
    absent = [str(p) for p in sources if not p.is_file()]
    if absent:
        raise ConfigError(f"--files: not found: {absent}")
    if not command.strip():
        raise ConfigError("--command: expected the command that made the files")
    if not (load or notes):
        raise ConfigError("--load / --notes: say how the run ran (the machine's load at its start, what else ran)")
    if not re.fullmatch(r"[0-9a-f]{40}", commit):
        raise ConfigError(f"--commit: expected 40 hex digits, got {commit!r}")
    if date is None:
        date = datetime.fromtimestamp(max(p.stat().st_mtime for p in sources)).astimezone().isoformat(timespec="seconds")
    tmp = folder.with_name(f".{name}.tmp-{os.getpid()}")
    tmp.mkdir(parents=True)
    for path in sources:
        shutil.copyfile(path, tmp / path.name)
    source = {"command": command, "commit": commit, "date": date, "load": load, "notes": notes}
    if wall_s is not None:
        source["wall_s"] = wall_s
    source["files"] = {p.name: sha256(tmp / p.name) for p in sources}
    write_json(tmp / "source.json", source, indent=2)
    os.replace(tmp, folder)
    return folder


def merge(parts: Sequence[Evidence]) -> Evidence:
    """The runs of one seed as one :class:`Evidence`: each file's rows concatenated, a row that several runs
    wrote identically (a reference row both protocols score) kept once."""
    tables: dict[str, list[dict]] = {}
    for part in parts:
        for file, rows in part.tables.items():
            kept = tables.setdefault(file, [])
            seen = {tuple(sorted(r.items())) for r in kept}
            kept.extend(r for r in rows if tuple(sorted(r.items())) not in seen)
    return Evidence(" + ".join(p.name for p in parts), parts[0].source, tables, tuple(parts))


def provenance(evidence: Sequence[Evidence]) -> str:
    """One line under a generated block: the evidence folders, their commits and dates."""
    runs = [run for e in evidence for run in e.runs()]
    commits = sorted({e.source["commit"][:7] for e in runs})
    dates = sorted({str(e.source["date"])[:10] for e in runs})
    names = ", ".join(f"`{EVIDENCE_DIR.as_posix()}/{e.name}/`" for e in runs)
    return (f"*Generated by `python recipes/docs_tables.py` from {names} (commit {', '.join(commits)}; "
            f"{' to '.join(dict.fromkeys([dates[0], dates[-1]]))}).*")


# --- rows ---------------------------------------------------------------------------------------------------------

def index(rows: Iterable[dict], key: Sequence[str], what: str) -> dict[tuple, dict]:
    """``rows`` by ``key``; two rows with one key (a column the generator does not know tells them apart) are
    an error naming the columns that differ, so nothing is averaged over an identity it cannot see."""
    out: dict[tuple, dict] = {}
    for row in rows:
        k = tuple(protocol_of(row) if c == "protocol" else row.get(c, "") for c in key)
        if k in out:
            value = lambda r, c: protocol_of(r) if c == "protocol" else r.get(c)  # noqa: E731 (a column's value as keyed)
            differ = sorted(c for c in set(row) | set(out[k]) if value(row, c) != value(out[k], c))
            raise ConfigError(
                f"{what}: two rows with {dict(zip(key, k))} (they differ in {differ}); a generator must filter on "
                "every identity column its table does not show"
            )
        out[k] = row
    return out


def _float(row: dict | None, column: str) -> float | None:
    if row is None or row.get(column) in ("", None):
        return None
    value = float(row[column])
    return None if math.isnan(value) else value


@dataclass(frozen=True)
class Cell:
    """A metric over seeds: mean and 95% t-interval over the seeds' values (one seed: the run's own CI)."""

    mean: float
    low: float
    high: float
    seeds: int

    def text(self, ci: bool = True) -> str:
        """``mean [low, high]``; the mean alone where there is no interval (one value)."""
        if not ci or (self.seeds == 1 and self.low == self.high == self.mean):
            return f"{self.mean:.3f}"
        return f"{self.mean:.3f} [{self.low:.3f}, {self.high:.3f}]"

    def holds(self, value: float) -> bool:
        return self.low <= value <= self.high


def over_seeds(per_seed: Sequence[Mapping[tuple, dict]], key: tuple, column: str,
               interval: tuple[str, str] | None = None, every: bool = True) -> Cell | None:
    """``column`` of ``key`` over the seeds' indexes, as a :class:`Cell`: over every seed (None where one lacks
    it), or with ``every=False`` over the seeds that have it (None where none does). One seed: its own interval
    (over people) where ``interval`` names its columns."""
    values = [_float(idx.get(key), column) for idx in per_seed]
    if not every:
        per_seed = [idx for idx, v in zip(per_seed, values) if v is not None]
        values = [v for v in values if v is not None]
    if not values or any(v is None for v in values):
        return None
    if len(values) == 1 and interval is not None:
        row = per_seed[0][key]
        return Cell(values[0], float(row[interval[0]]), float(row[interval[1]]), 1)
    mean, low, high = mean_ci(values)
    return Cell(mean, low, high, len(values))


def _seeds(evidence: Sequence[Evidence]) -> str:
    return f"{len(evidence)} seed{'s' if len(evidence) > 1 else ''}"


def _protocols(rows: Iterable[dict]) -> list[str]:
    """The protocols of ``rows``: ours first, then each option alone in the run's order, then the authors'."""
    found = list(dict.fromkeys(protocol_of(r) for r in rows))
    return [p for p in (OURS, *[p for p in found if p not in (OURS, AUTHORS)], AUTHORS) if p in found]


def _label(protocol: str) -> str:
    if protocol == OURS:
        return "ours"
    if protocol == AUTHORS:
        return "the authors' protocol"
    return f"`{protocol}` alone"


# --- Table 1 --------------------------------------------------------------------------------------------------

TABLE1_FILE = "zero_shot.csv"
TABLE1_KEY = ("protocol", "env", "backbone", "head")
#: seed 0 ran protocol=both with both heads (every option alone); seeds 1 and 2 the prior heads under ours and the
#: authors' protocol, each a run
TABLE1_SEEDS = ("table1-all-seed0", ("table1-prior-seed1-ours", "table1-prior-seed1-authors"),
                ("table1-prior-seed2-ours", "table1-prior-seed2-authors"))
#: the cells the paper reports that the README's summary shows (Table 1's prior rows of two backbones)
HEADLINE = (("transformer", "prior"), ("shallow_linear", "prior"))
#: the cells of the attribution (the two backbones the runs train), in the paper's order
ATTRIBUTED = (("shallow_linear", "no_prior"), ("shallow_linear", "prior"), ("transformer", "no_prior"),
              ("transformer", "prior"))
ENV_ORDER = ("small", "medium", "large")
MODEL_NAMES = {"transformer": "Transformer", "shallow_linear": "ShallowLinear", "deep_linear": "DeepLinear",
               "mlp": "MLP"}
CHOICE_CI = ("choice_ci_low", "choice_ci_high")


def table1_indexes(evidence: Sequence[Evidence], split: str = "test", regime: str = "zero_shot") -> list[dict]:
    """Each seed's Table 1 rows of ``split`` and ``regime`` by (protocol, env, backbone, head)."""
    return [
        index((r for r in e.rows(TABLE1_FILE) if r["split"] == split and r["regime"] == regime), TABLE1_KEY,
              f"{EVIDENCE_DIR / e.name}/{TABLE1_FILE}")
        for e in evidence
    ]


def _envs(per_seed: Sequence[Mapping[tuple, dict]]) -> list[str]:
    found = {k[1] for idx in per_seed for k in idx}
    return [e for e in ENV_ORDER if e in found] + sorted(found - set(ENV_ORDER))


def _model(backbone: str, head: str) -> str:
    return f"{MODEL_NAMES.get(backbone, backbone)}/{head.replace('_', '-')}"


#: where the paper's number lies: within the CI of ... (key -> what a table prints)
WITHIN = {"authors": "the authors'", "ours": "ours", "both": "both", "neither": "neither"}


def _within(theirs: float, ours: Cell | None, authors: Cell | None) -> str:
    """A key of :data:`WITHIN`."""
    inside = [name for name, cell in (("ours", ours), ("authors", authors)) if cell and cell.holds(theirs)]
    return {0: "neither", 1: inside[0] if inside else "", 2: "both"}[len(inside)]


def table1_headline(evidence: Sequence[Evidence]) -> str:
    per_seed = table1_indexes(evidence)
    body, verdicts = [], []
    for env in _envs(per_seed):
        for backbone, head in HEADLINE:
            theirs = paper.table1(env, backbone, head)
            ours = over_seeds(per_seed, (OURS, env, backbone, head), "accuracy_choice", CHOICE_CI)
            authors = over_seeds(per_seed, (AUTHORS, env, backbone, head), "accuracy_choice", CHOICE_CI)
            if theirs is None or ours is None:
                continue
            verdicts.append(_within(theirs, ours, authors))
            body.append([env, _model(backbone, head), f"{theirs:.3f}", ours.text(),
                         authors.text() if authors else "—", WITHIN[verdicts[-1]]])
    header = ["env", "model", "paper", f"ours ({_seeds(evidence)})", f"the authors' protocol ({_seeds(evidence)})",
              "the paper within the CI of"]
    theirs_in = sum(v in ("authors", "both") for v in verdicts)
    ours_in = sum(v in ("ours", "both") for v in verdicts)
    return "\n".join([
        markdown_table(header, body), "",
        "Test people, first episode, `accuracy_choice` (the paper's metric: decisions with ≥ 2 vacant locations), "
        "quick scale; mean [95% t-interval over seeds, each seed a whole study]. "
        f"**The paper's number lies within the authors' protocol's interval in {theirs_in} of {len(verdicts)} cells, "
        f"within ours' in {ours_in}.**",
    ])


def table1_attribution(evidence: Sequence[Evidence]) -> str:
    per_seed = table1_indexes(evidence)
    protocols = _protocols(r for idx in per_seed for r in idx.values())
    options = [p for p in protocols if p not in (OURS, AUTHORS)]
    body, verdicts, option_seeds = [], [], set()
    for env in _envs(per_seed):
        for backbone, head in ATTRIBUTED:
            theirs = paper.table1(env, backbone, head)
            ours = over_seeds(per_seed, (OURS, env, backbone, head), "accuracy_choice", CHOICE_CI, every=False)
            if theirs is None or ours is None:
                continue
            authors = over_seeds(per_seed, (AUTHORS, env, backbone, head), "accuracy_choice", CHOICE_CI, every=False)
            moves = []
            for option in options:  # paired within each seed that ran both
                pairs = [(_float(idx.get((option, env, backbone, head)), "accuracy_choice"),
                          _float(idx.get((OURS, env, backbone, head)), "accuracy_choice")) for idx in per_seed]
                pairs = [a - b for a, b in pairs if a is not None and b is not None]
                option_seeds.add(len(pairs))
                moves.append(f"{_mean(pairs):+.3f}" if pairs else "—")
            verdict = _within(theirs, ours, authors)
            verdicts.append((ours.seeds, verdict))
            body.append([env, _model(backbone, head), f"{theirs:.3f}", str(ours.seeds), ours.text(),
                         authors.text() if authors else "—", *moves, WITHIN[verdict]])
    header = ["env", "model", "paper", "seeds", "ours", "the authors' protocol",
              *[f"{o.removeprefix('authors_')} alone" for o in options], "the paper within the CI of"]
    counts = []
    for seeds in sorted({n for n, _ in verdicts}, reverse=True):
        found = [v for n, v in verdicts if n == seeds]
        count = {v: found.count(v) for v in WITHIN}
        counts.append(
            f"of the {len(found)} cells of {seeds} seed{'s' if seeds > 1 else ''}, **{len(found) - count['neither']} lie "
            f"within a protocol's CI** (the authors' only {count['authors']}, ours only {count['ours']}, both "
            f"{count['both']}; neither {count['neither']})"
        )
    alone = ", ".join(str(n) for n in sorted(option_seeds - {0})) or "0"
    return "\n".join([
        markdown_table(header, body), "",
        "`accuracy_choice`, test people, first episode, quick scale; mean [95% t-interval over the seeds; with one "
        "seed, its interval over the 100 test people, which is narrower]. \"alone\": that option on top of ours, "
        f"minus ours, paired within a seed ({alone} seed{'s' if alone != '1' else ''}: the runs of every option). "
        f"The paper's number: {'; '.join(counts)}.",
    ])


def table1_authors_score(evidence: Sequence[Evidence]) -> str:
    """Fact 5: the authors' episode accuracy (``accuracy_authors``) beside ``accuracy_choice``."""
    per_seed = table1_indexes(evidence)
    body = []
    for env in _envs(per_seed):
        for backbone, head in ATTRIBUTED:
            theirs = paper.table1(env, backbone, head)
            cells = []
            for protocol in (OURS, AUTHORS):
                choice = over_seeds(per_seed, (protocol, env, backbone, head), "accuracy_choice", every=False)
                scored = over_seeds(per_seed, (protocol, env, backbone, head), "accuracy_authors", every=False)
                cells += ["—", "—"] if choice is None or scored is None else [choice.text(False), scored.text()]
            if theirs is not None and cells[0] != "—":
                body.append([env, _model(backbone, head), f"{theirs:.3f}", *cells])
        for reference in REFERENCE_ROWS:  # read nothing of the person: random, the population-mean theta
            choice = over_seeds(per_seed, (OURS, env, reference, "-"), "accuracy_choice")
            scored = over_seeds(per_seed, (OURS, env, reference, "-"), "accuracy_authors")
            if choice and scored:
                body.append([env, reference.replace("_", " "), "", choice.text(False), scored.text(False), "", ""])
    header = ["env", "model", "paper", "ours, `accuracy_choice`", "ours, their score", "the authors' protocol, "
              "`accuracy_choice`", "the authors' protocol, their score"]
    return "\n".join([
        markdown_table(header, body), "",
        "Test people, first episode; mean over the seeds that ran the cell (the attribution table gives how many); "
        "their score with its 95% t-interval over those seeds.",
    ])


def _table1_figure_data(evidence: Sequence[Evidence]) -> dict:
    per_seed = table1_indexes(evidence)
    cells = []
    for env in _envs(per_seed):
        for backbone, head in HEADLINE:
            theirs = paper.table1(env, backbone, head)
            found = {p: over_seeds(per_seed, (p, env, backbone, head), "accuracy_choice", CHOICE_CI) for p in (OURS, AUTHORS)}
            if theirs is None or found[OURS] is None:
                continue
            cells.append({"env": env, "model": _model(backbone, head), "paper": theirs, **{
                p: None if c is None else [round(c.mean, 6), round(c.low, 6), round(c.high, 6)] for p, c in found.items()}})
    return {"cells": cells, "seeds": len(evidence)}


def _table1_figure_draw(data: dict, path: Path) -> None:
    plt = pyplot()
    models = list(dict.fromkeys(c["model"] for c in data["cells"]))
    envs = list(dict.fromkeys(c["env"] for c in data["cells"]))
    fig, axes = plt.subplots(1, len(models), figsize=(4.2 * len(models), 3.4), sharey=True, squeeze=False)
    series = (("paper", "the paper", "#555555"), (OURS, "ours", "#1f77b4"), (AUTHORS, "the authors' protocol", "#d62728"))
    width = 0.26
    for ax, model in zip(axes[0], models):
        for i, (key, label, color) in enumerate(series):
            xs, ys, errs = [], [], [[], []]
            for j, env in enumerate(envs):
                cell = next((c for c in data["cells"] if c["env"] == env and c["model"] == model), None)
                value = None if cell is None else cell[key]
                if value is None:
                    continue
                mean, low, high = (value, value, value) if key == "paper" else value
                xs.append(j + (i - 1) * width)
                ys.append(mean)
                errs[0].append(mean - low)
                errs[1].append(high - mean)
            if xs:
                ax.bar(xs, ys, width, color=color, label=label, yerr=None if key == "paper" else errs, capsize=3)
        ax.set_xticks(range(len(envs)), envs)
        ax.set_xlim(-0.6, len(envs) - 0.4)
        ax.set_title(model)
        ax.set_ylim(0, 1)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("zero-shot accuracy (accuracy_choice)")
    axes[0][-1].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Table 1, prior heads: the paper, ours and the authors' protocol ({data['seeds']} seeds, 95% CI)",
                 fontsize=10)
    fig.tight_layout()
    save_png(fig, path, data)


# --- the adaptation study ---------------------------------------------------------------------------------------

#: seed 0 ran protocol=both (every option alone); seed 1 ours and the authors' protocol, each a run (a third seed did not
#: fit the session that made the evidence)
ADAPT_SEEDS = ("adapt-small-seed0", ("adapt-small-seed1-ours", "adapt-small-seed1-authors"))
PAPER_METHODS = ("linear", "blrhac", "online_transformer")
METHOD_NAMES = {"linear": "Linear", "blrhac": "BLR-HAC", "online_transformer": "OT"}
#: the report's tracking tolerance (``report.report.tracking_claim``): mean |BLR-HAC - OT| over the episodes
TRACKING_TOLERANCE = 0.05


def stationary_curves(evidence: Evidence, split: str = "test", env: str | None = None) -> dict[tuple, dict[int, dict]]:
    """(protocol, env, method) -> episode -> row: the stationary curves without asking, scored episodes only."""
    rows = [r for r in evidence.rows("adaptation.csv") if r["setting"] == "stationary" and r["split"] == split
            and not r.get("ask_epsilon") and int(r["episode"]) >= 1 and (env is None or r["env"] == env)]
    idx = index(rows, ("protocol", "env", "method", "episode"), f"{EVIDENCE_DIR / evidence.name}/adaptation.csv")
    curves: dict[tuple, dict[int, dict]] = {}
    for (protocol, env_, method, episode), row in idx.items():
        curves.setdefault((protocol, env_, method), {})[int(episode)] = row
    return curves


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values)


def _curve_stats(curve: Mapping[int, dict]) -> dict[str, float]:
    first = min(curve)
    out = {"first": float(curve[first]["accuracy"]), "mean": _mean([float(r["accuracy"]) for r in curve.values()])}
    firsts = [_float(r, "accuracy_first") for r in curve.values()]
    if firsts and all(v is not None for v in firsts):
        out["first_decisions"] = _mean(firsts)
    return out


def _adapt_envs(evidence: Sequence[Evidence]) -> list[str]:
    found = {r["env"] for e in evidence for r in e.rows("adaptation.csv")}
    return [e for e in ENV_ORDER if e in found] + sorted(found - set(ENV_ORDER))


def adaptation_stationary(evidence: Sequence[Evidence]) -> str:
    per_seed = [stationary_curves(e) for e in evidence]
    protocols = _protocols({"protocol": k[0]} for curves in per_seed for k in curves)
    body = []
    for env in _adapt_envs(evidence):
        for protocol in protocols:
            # the seeds that ran this protocol (seed 0 ran every option alone, the others ours and the authors')
            seeds = [c for c in per_seed if all((protocol, env, m) in c for m in PAPER_METHODS)]
            if not seeds:
                continue
            stats = {}
            for method in PAPER_METHODS:
                per = [_curve_stats(c[(protocol, env, method)]) for c in seeds]
                stats[method] = {k: _mean([p[k] for p in per]) for k in per[0] if all(k in p for p in per)}
            gap = stats["online_transformer"]["mean"] - stats["blrhac"]["mean"]
            first_right = stats["online_transformer"].get("first_decisions")
            body.append([env, _label(protocol), str(len(seeds)),
                         " / ".join(f"{stats[m]['first']:.3f}" for m in PAPER_METHODS),
                         " / ".join(f"{stats[m]['mean']:.3f}" for m in PAPER_METHODS), f"{gap:+.3f}",
                         "—" if first_right is None else f"{first_right:.3f}"])
    header = ["env", "protocol", "seeds", "episode 1: Linear / BLR-HAC / OT", "mean over the episodes",
              "OT − BLR-HAC (mean)", "OT's first decisions right"]
    return "\n".join([
        markdown_table(header, body), "",
        "Stationary setting (Fig. 3), test people, accuracy over all decisions after the warm-up; mean over the "
        "seeds that ran the protocol. OT: the Online Transformer; \"first decisions right\": the share of its "
        "episodes' first decisions that were right (the authors' padding shows ψ each episode's first label).",
    ])


def _switch_index(evidence: Evidence, split: str = "test") -> dict[tuple, dict]:
    return index((r for r in evidence.rows("adaptation_switch.csv") if r["split"] == split),
                 ("protocol", "env", "method"), f"{EVIDENCE_DIR / evidence.name}/adaptation_switch.csv")


def _drops_least(idx: Mapping[tuple, dict], protocol: str, env: str, column: str) -> bool | None:
    drops = {m: _float(idx.get((protocol, env, m)), column) for m in PAPER_METHODS}
    if any(v is None for v in drops.values()):
        return None
    return min(drops, key=drops.get) == "blrhac"


def adaptation_switch(evidence: Sequence[Evidence]) -> str:
    per_seed = [_switch_index(e) for e in evidence]
    protocols = _protocols({"protocol": k[0]} for idx in per_seed for k in idx)
    body = []
    for env in _adapt_envs(evidence):
        for protocol in protocols:
            seeds = [idx for idx in per_seed if all((protocol, env, m) in idx for m in PAPER_METHODS)]
            if not seeds:
                continue
            cells = []
            for column in ("drop", "drop_authors"):
                found = [over_seeds(seeds, (protocol, env, m), column) for m in PAPER_METHODS]
                cells.append("—" if None in found else " / ".join(c.text(False) for c in found))
            least = [_drops_least(idx, protocol, env, "drop") for idx in seeds]
            cells.append(f"{sum(bool(v) for v in least)}/{len(least)}")
            body.append([env, _label(protocol), str(len(seeds)), *cells])
    header = ["env", "protocol", "seeds", "drop at the switch: Linear / BLR-HAC / OT",
              "the same, scored as their evaluators score", "seeds where BLR-HAC drops least"]
    return "\n".join([
        markdown_table(header, body), "",
        "Nonstationary setting (Fig. 4), test people: accuracy at the last episode before the switch minus the first "
        "after it; mean over the seeds that ran the protocol. Their score (`drop_authors`, fact 5): BLR-HAC's and "
        "Linear's switching evaluator scores a rolling window that restarts with every person.",
    ])


def adaptation_lr(evidence: Sequence[Evidence]) -> str:
    """The Online Transformer's learning rate kept on the eval split, per seed and fine-tuning loss."""
    body = {}
    for e in evidence:
        for r in e.rows("ot_lr_sweep.csv"):
            if str(r["chosen"]).lower() == "true":
                body.setdefault((r["env"], r.get("finetune_loss") or "bc_mean"), []).append(f"{float(r['ot_lr']):.0e}")
    rows = [[env, f"`{loss}`", ", ".join(lrs)] for (env, loss), lrs in body.items()]
    return "\n".join([
        markdown_table(["env", "fine-tuning loss", f"lr kept on eval (seeds {', '.join(str(i) for i in range(len(evidence)))})"], rows), "",
        "From the paper's grid 1e-2 … 1e-5, 25 eval people per lr (`ot_lr_sweep.csv`).",
    ])


def _claim_seeds(values: Sequence[bool | None]) -> str:
    """A claim judged per seed: **holds** (every seed), **fails** (none) or **holds in k/S seeds**."""
    if any(v is None for v in values) or not values:
        return "not checkable"
    held, seeds = sum(values), len(values)
    if held == seeds:
        return f"**holds** ({held}/{seeds} seeds)"
    if held == 0:
        return f"**fails** (0/{seeds} seeds)"
    return f"**holds in {held}/{seeds} seeds**"


def _all(values: Sequence[bool | None]) -> bool | None:
    return None if any(v is None for v in values) else all(values)


def adaptation_claims(evidence: Sequence[Evidence]) -> str:
    """One line per claim of the paper's adaptation section, under ours and the authors' protocol."""
    curves = [stationary_curves(e) for e in evidence]
    switches = [_switch_index(e) for e in evidence]
    envs = _adapt_envs(evidence)
    lines = []

    def start(c, protocol):
        out = []
        for env in envs:
            got = [c.get((protocol, env, m)) for m in PAPER_METHODS]
            if None in got:
                return None
            lin, bl, ot = (float(g[min(g)]["accuracy"]) for g in got)
            out.append(bl > lin and ot > lin)
        return all(out)

    def tracks(c, protocol):
        out = []
        for env in envs:
            bl, ot = c.get((protocol, env, "blrhac")), c.get((protocol, env, "online_transformer"))
            if bl is None or ot is None:
                return None
            gaps = [float(bl[e]["accuracy"]) - float(ot[e]["accuracy"]) for e in bl if e in ot]
            out.append(_mean([abs(g) for g in gaps]) <= TRACKING_TOLERANCE)
        return all(out)

    def signed_gap(protocol):
        gaps = []
        for c in curves:
            for env in envs:
                bl, ot = c.get((protocol, env, "blrhac")), c.get((protocol, env, "online_transformer"))
                if bl and ot:
                    gaps.append(_mean([float(bl[e]["accuracy"]) - float(ot[e]["accuracy"]) for e in bl if e in ot]))
        return _mean(gaps) if gaps else float("nan")

    def verdicts(judge, protocol):
        return _claim_seeds([judge(c, protocol) for c in curves])

    scope = ", ".join(envs)
    lines.append(
        f"- **BLR-HAC and the Online Transformer start above Linear** (episode 1, {scope}): ours {verdicts(start, OURS)}; "
        f"the authors' protocol {verdicts(start, AUTHORS)}. *…and the gap grows with env size*: "
        + ("not checked here (one env)." if len(envs) < 2 else "see the report.")
    )
    lines.append(
        f"- **BLR-HAC tracks the Online Transformer** (mean |gap| over the episodes ≤ {TRACKING_TOLERANCE}, stationary, "
        f"{scope}): ours {verdicts(tracks, OURS)} (BLR-HAC − OT {signed_gap(OURS):+.3f}); the authors' protocol "
        f"{verdicts(tracks, AUTHORS)} ({signed_gap(AUTHORS):+.3f})."
    )
    least = {p: _claim_seeds([_all([_drops_least(s, p, env, "drop") for env in envs]) for s in switches])
             for p in (OURS, AUTHORS)}
    scored = _claim_seeds([_all([_drops_least(s, AUTHORS, env, "drop_authors") for env in envs]) for s in switches])
    lines.append(
        f"- **At the switch BLR-HAC drops least** ({scope}): ours {least[OURS]}; the authors' protocol "
        f"{least[AUTHORS]}, and {scored} scored as their evaluators score."
    )
    return "\n".join([*lines, "", f"Test people of {scope}, {_seeds(evidence)}, each a whole study (its own population, "
                                   "data and ψ); a claim holds in a seed when it holds there."])


# --- the scale curve ---------------------------------------------------------------------------------------------

#: the scale curve: small, Transformer/prior, seed 0, one run per protocol
SCALE_CURVE = ("scale-curve-small-ours-seed0", "scale-curve-small-authors-seed0")


def scale_curve(evidence: Sequence[Evidence]) -> str:
    rows = []
    for e in evidence:
        found = e.rows("scale_curve.csv")
        index(found, ("budget", "protocol", "env", "backbone", "head"), f"{EVIDENCE_DIR / e.name}/scale_curve.csv")
        rows += [r for r in found if r["head"] != "-" or e is evidence[0]]  # the references once
    return scale_curve_markdown(rows)


# --- asking ------------------------------------------------------------------------------------------------------

ASKING_SEEDS = ("asking-small-seed0",)
ASKING_KEY = ("env", "split", "setting", "method", "ask_epsilon")


def _asking_indexes(evidence: Sequence[Evidence]) -> list[dict]:
    return [index((r for r in e.rows("asking_summary.csv") if r["setting"] == "stationary"), ASKING_KEY,
                  f"{EVIDENCE_DIR / e.name}/asking_summary.csv") for e in evidence]


def _eps(value: str) -> str:
    return "" if value in ("", None) else f"{float(value):g}"


def _asking_cells(per_seed: Sequence[Mapping[tuple, dict]]) -> list[tuple[str, str]]:
    found = {(k[0], k[1]) for idx in per_seed for k in idx}
    return sorted(found, key=lambda c: (ENV_ORDER.index(c[0]) if c[0] in ENV_ORDER else 99, c[1]))


def asking_interventions(evidence: Sequence[Evidence]) -> str:
    """The posterior against BLR-HAC: interventions per person, without asking and both asking at the same ε."""
    per_seed = _asking_indexes(evidence)
    epsilons = sorted({float(k[4]) for idx in per_seed for k in idx if k[4] not in ("", None)})
    eps = epsilons[0] if epsilons else None
    body = []
    for env, split in _asking_cells(per_seed):
        plain = {m: over_seeds(per_seed, (env, split, "stationary", m, ""), "interventions")
                 for m in ("blrhac", "blrhac_bayes", "blrhac_alpaca")}
        if plain["blrhac"] is None or plain["blrhac_bayes"] is None:
            continue
        fewer = []
        for idx in per_seed:
            a, b = (_float(idx.get((env, split, "stationary", m, "")), "interventions") for m in ("blrhac_bayes", "blrhac"))
            fewer.append(f"{100 * (1 - a / b):.0f}")
        mean_fewer = 1 - plain["blrhac_bayes"].mean / plain["blrhac"].mean
        asked = "—"
        if eps is not None:
            key = next((k[4] for k in per_seed[0] if k[:4] == (env, split, "stationary", "blrhac") and k[4]
                        and float(k[4]) == eps), None)
            if key is not None:
                cells = {m: (over_seeds(per_seed, (env, split, "stationary", m, key), "interventions"),
                             over_seeds(per_seed, (env, split, "stationary", m, key), "error_rate"))
                         for m in ("blrhac", "blrhac_bayes")}
                if all(i is not None and e is not None for i, e in cells.values()):
                    asked = (f"{cells['blrhac'][0].mean:.1f} / {cells['blrhac_bayes'][0].mean:.1f} "
                             f"({cells['blrhac'][1].mean:.3f} / {cells['blrhac_bayes'][1].mean:.3f})")
        alpaca = "—" if plain["blrhac_alpaca"] is None else f"{plain['blrhac_alpaca'].mean:.1f}"
        body.append([env, split, f"{plain['blrhac'].mean:.1f}", f"{plain['blrhac_bayes'].mean:.1f}",
                     f"{100 * mean_fewer:.0f}% ({', '.join(fewer)})", alpaca, asked])
    header = ["env", "split", "BLR-HAC", "`blrhac_bayes`", "fewer (per seed, %)", "`blrhac_alpaca`",
              f"both asking at ε = {eps:g}: BLR-HAC / bayes (error of placements)" if eps is not None else "both asking"]
    return "\n".join([
        markdown_table(header, body), "",
        f"Interventions per person over the scored episodes, stationary, without asking (= corrections) unless said; "
        f"mean over {_seeds(evidence)} (each a whole study: its own population, data and ψ).",
    ])


def asking_error(evidence: Sequence[Evidence]) -> str:
    """The error rate of the placements made, against the target ε, for the posterior and BLR-HAC."""
    per_seed = _asking_indexes(evidence)
    body = []
    for env, split in _asking_cells(per_seed):
        for method in ("blrhac_bayes", "blrhac"):
            keys = sorted({k[4] for k in per_seed[0] if k[:4] == (env, split, "stationary", method) and k[4]},
                          key=float)
            cells = []
            for key in keys:
                rates = [_float(idx.get((env, split, "stationary", method, key)), "error_rate") for idx in per_seed]
                questions = over_seeds(per_seed, (env, split, "stationary", method, key), "questions")
                if None in rates or questions is None:
                    continue
                cells.append(f"ε {_eps(key)}: {min(rates):.3f}–{max(rates):.3f} ({questions.mean:.1f} q.)")
            base = over_seeds(per_seed, (env, split, "stationary", method, ""), "error_rate")
            if cells:
                body.append([env, split, f"`{method}`", "—" if base is None else f"{base.mean:.3f}", "; ".join(cells)])
    return "\n".join([
        markdown_table(["env", "split", "method", "error without asking", "asking: error of the placements made, "
                        "lowest–highest seed (questions per person)"], body), "",
        f"Stationary, {_seeds(evidence)}; τ calibrated on the eval split for each ε.",
    ])


def asking_regret(evidence: Sequence[Evidence]) -> str:
    """The early adaptation: regret per decision up to each person's 5th correction, without asking."""
    per_seed = _asking_indexes(evidence)
    methods = [m for m in ("linear", "blrhac", "blrhac_bayes", "blrhac_thompson", "blrhac_alpaca")
               if any(k[3] == m for idx in per_seed for k in idx)]
    body = []
    for env, split in _asking_cells(per_seed):
        cells = []
        for method in methods:
            key = (env, split, "stationary", method, "")
            regret, decisions, censored = (over_seeds(per_seed, key, c) for c in
                                           ("first5_regret", "first5_decisions", "first5_censored"))
            cells.append("—" if None in (regret, decisions, censored) else
                         f"{regret.mean:.3f} ({decisions.mean:.1f}; {100 * censored.mean:.0f}%)")
        body.append([env, split, *cells])
    return "\n".join([
        markdown_table(["env", "split", *[f"`{m}`" for m in methods]], body), "",
        f"Regret per decision over the decisions up to each person's 5th correction (how many decisions that span "
        f"holds; the share of people censored: fewer than 5 corrections in all); stationary, without asking, mean over "
        f"{_seeds(evidence)}.",
    ])


def asking_update_cost(evidence: Sequence[Evidence]) -> str:
    """The posterior's update against BLR-HAC's (``compute.csv``, batch 1)."""
    body = []
    for env in ENV_ORDER:
        ratios, bayes, base = [], [], []
        for e in evidence:
            rows = index((r for r in e.rows("compute.csv") if r["env"] == env), ("method",),
                         f"{EVIDENCE_DIR / e.name}/compute.csv")
            a, b = _float(rows.get(("blrhac_bayes",)), "latency_update_us"), _float(rows.get(("blrhac",)), "latency_update_us")
            if a is not None and b is not None:
                bayes.append(a), base.append(b), ratios.append(a / b)
        if ratios:
            body.append([env, f"{min(bayes):,.0f}–{max(bayes):,.0f}", f"{min(base):,.0f}–{max(base):,.0f}",
                         f"{min(ratios):.1f}–{max(ratios):.1f}×"])
    return "\n".join([
        markdown_table(["env", "`blrhac_bayes` µs per update", "BLR-HAC µs per update", "ratio"], body), "",
        f"Batch 1, the latency helper (`compute.csv`), lowest–highest over {_seeds(evidence)}.",
    ])


# --- the registry ------------------------------------------------------------------------------------------------

DOCS_TABLES.register("table1_headline", DocsTable(TABLE1_SEEDS, table1_headline))
DOCS_TABLES.register("table1_attribution", DocsTable(TABLE1_SEEDS, table1_attribution))
DOCS_TABLES.register("table1_authors_score", DocsTable(TABLE1_SEEDS, table1_authors_score))
DOCS_TABLES.register("adaptation_claims", DocsTable(ADAPT_SEEDS, adaptation_claims))
DOCS_TABLES.register("adaptation_stationary", DocsTable(ADAPT_SEEDS, adaptation_stationary))
DOCS_TABLES.register("adaptation_switch", DocsTable(ADAPT_SEEDS, adaptation_switch))
DOCS_TABLES.register("adaptation_lr", DocsTable(ADAPT_SEEDS, adaptation_lr))
DOCS_TABLES.register("scale_curve", DocsTable(SCALE_CURVE, scale_curve))
DOCS_TABLES.register("asking_interventions", DocsTable(ASKING_SEEDS, asking_interventions))
DOCS_TABLES.register("asking_error", DocsTable(ASKING_SEEDS, asking_error))
DOCS_TABLES.register("asking_regret", DocsTable(ASKING_SEEDS, asking_regret))
DOCS_TABLES.register("asking_update_cost", DocsTable(ASKING_SEEDS, asking_update_cost))
DOCS_FIGURES.register("table1_prior", DocsFigure(
    TABLE1_SEEDS, "docs/figures/table1-prior.png", _table1_figure_data, _table1_figure_draw))


# --- the worked ablation (issue 42: docs/ablations.md) -------------------------------------------------------------

#: Table 1 with the default loss and the label-smoothed one (``losses=[bc,{name:bc_smooth,epsilon:0.1}]``)
ABLATION_LOSSES = ("ablation-bc-smooth",)
#: the adaptation study with the default rule and the normalised perceptron, for Linear and BLR-HAC
ABLATION_RULES = ("ablation-normalised",)
ABLATION_RULE_METHODS = ("linear", "blrhac")


def ablation_losses(evidence: Sequence[Evidence]) -> str:
    """Every model of Table 1 under each pretraining loss of the run (the ``loss`` column), test people, first
    episode: the paper's metric with its CI over people, and each other loss's difference to the first."""
    (run,) = evidence
    rows = [r for r in run.rows(TABLE1_FILE) if r["split"] == "test" and r["regime"] == "zero_shot" and r["head"] != "-"]
    idx = index(rows, ("protocol", "env", "backbone", "head", "loss"), f"{EVIDENCE_DIR / run.name}/{TABLE1_FILE}")
    losses = list(dict.fromkeys(k[4] for k in idx))
    body = []
    for protocol, env, backbone, head in dict.fromkeys(k[:4] for k in idx):
        cells = [idx.get((protocol, env, backbone, head, loss)) for loss in losses]
        first = cells[0]
        text = ["—" if r is None else f"{float(r['accuracy_choice']):.3f} [{float(r['choice_ci_low']):.3f}, "
                f"{float(r['choice_ci_high']):.3f}]" for r in cells]
        deltas = []
        for r in cells[1:]:
            if r is None or first is None:
                deltas.append("—")
                continue
            overlap = float(r["choice_ci_low"]) <= float(first["choice_ci_high"]) and float(first["choice_ci_low"]) <= float(r["choice_ci_high"])
            deltas.append(f"{float(r['accuracy_choice']) - float(first['accuracy_choice']):+.3f}" + ("" if overlap else " (CIs apart)"))
        body.append([env, _model(backbone, head), *text, *deltas])
    header = ["env", "model", *(f"`{loss}`" for loss in losses), *(f"`{loss}` − `{losses[0]}`" for loss in losses[1:])]
    return "\n".join([
        markdown_table(header, body), "",
        "Test people, first episode (zero-shot), `accuracy_choice` (the paper's metric) [95% CI over people]; one "
        "model per loss and backbone x head, each its own folder (`models/<backbone>-<head>-<loss spec>`).",
    ])


def _rule_rows(run: Evidence, split: str = "test") -> dict[tuple, dict]:
    rows = [r for r in run.rows("adaptation.csv") if r["split"] == split and not r.get("ask_epsilon")
            and int(r["episode"]) >= 1]
    return index(rows, ("protocol", "env", "setting", "method", "update", "episode"), f"{EVIDENCE_DIR / run.name}/adaptation.csv")


def _arms(idx: Mapping[tuple, dict]) -> list[tuple[str, str, str]]:
    """(env, method, rule) of every arm of the run: per env, Linear's then BLR-HAC's, each before its variants."""
    def order(arm):
        name = spec_name(arm[1])
        rank = ABLATION_RULE_METHODS.index(name) if name in ABLATION_RULE_METHODS else len(ABLATION_RULE_METHODS)
        return arm[0], rank, arm[1] != name

    return sorted(dict.fromkeys((k[1], k[3], k[4]) for k in idx), key=order)


def ablation_rules(evidence: Sequence[Evidence]) -> str:
    """Linear and BLR-HAC under each online rule (the ``update`` column): the stationary curve's first episode
    and mean, the nonstationary drop at the switch and the recovery by the last episode."""
    (run,) = evidence
    idx = _rule_rows(run)
    switch = index((r for r in run.rows("adaptation_switch.csv") if r["split"] == "test"), ("protocol", "env", "method", "update"),
                   f"{EVIDENCE_DIR / run.name}/adaptation_switch.csv")
    body = []
    for env, method, rule in _arms(idx):
        curve = [r for k, r in idx.items() if k[1:5] == (env, "stationary", method, rule)]
        s = switch.get((OURS, env, method, rule))
        label = METHOD_NAMES.get(spec_name(method), spec_name(method))
        body.append([env, label, f"`{rule}`",
                     f"{float(curve[0]['accuracy']):.3f}" if curve else "—",
                     f"{_mean([float(r['accuracy']) for r in curve]):.3f}" if curve else "—",
                     *("—" if s is None else f"{float(s[c]):.3f}" for c in ("before_switch", "after_switch")),
                     "—" if s is None else f"{float(s['drop']):+.3f}", "—" if s is None else f"{float(s['recovery']):+.3f}"])
    header = ["env", "method", "rule", "stationary: episode 1", "stationary: mean over the episodes",
              "nonstationary: before the switch", "after it", "drop", "recovery by the last episode"]
    return "\n".join([
        markdown_table(header, body), "",
        "Test people, accuracy over all decisions after the warm-up (mean over people; the CIs are in the figure "
        "and in `adaptation.csv`). Nonstationary: the last episode before the switch, the first after it, their "
        "difference, and the last episode minus the first after it.",
    ])


def _ablation_rules_data(evidence: Sequence[Evidence]) -> dict:
    (run,) = evidence
    idx = _rule_rows(run)
    curves = {}
    for env, method, rule in _arms(idx):
        for setting in ("stationary", "nonstationary"):
            points = sorted((int(k[5]), float(r["accuracy"]), float(r["ci_low"]), float(r["ci_high"]))
                            for k, r in idx.items() if k[1:5] == (env, setting, method, rule))
            if points:
                curves[f"{env}|{setting}|{method}|{rule}"] = points
    return {"curves": curves}


def _ablation_rules_draw(data: dict, path: Path) -> None:
    keys = [k.split("|") for k in data["curves"]]
    envs = list(dict.fromkeys(k[0] for k in keys))
    settings = [s for s in ("stationary", "nonstationary") if any(k[1] == s for k in keys)]
    fig, axes = pyplot().subplots(len(envs), len(settings), figsize=(5.2 * len(settings), 3.6 * len(envs)),
                                  squeeze=False, sharey=True)
    for i, env in enumerate(envs):
        for j, setting in enumerate(settings):
            ax = axes[i][j]
            for key, points in data["curves"].items():
                e, s, method, rule = key.split("|")
                if (e, s) != (env, setting):
                    continue
                label, color = _style(method)
                style = "-" if method == spec_name(method) else "--"
                x = [p[0] for p in points]
                ax.plot(x, [p[1] for p in points], label=f"{label.split(' (')[0]}, rule {rule}", color=color,
                        linestyle=style, marker="o", markersize=2.5, linewidth=1.6)
                ax.fill_between(x, [p[2] for p in points], [p[3] for p in points], color=color, alpha=0.12)
            ax.set_title(f"{env}, {setting} (test people)")
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.set_xlabel("episode")
            ax.set_ylabel("accuracy")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="lower right", handlelength=3.5)
    fig.suptitle("The worked ablation: the perceptron and the normalised perceptron (95% CI over people)")
    fig.tight_layout()
    save_png(fig, path, data)


DOCS_TABLES.register("ablation_losses", DocsTable(ABLATION_LOSSES, ablation_losses))
DOCS_TABLES.register("ablation_rules", DocsTable(ABLATION_RULES, ablation_rules))
DOCS_FIGURES.register("ablation_rules", DocsFigure(
    ABLATION_RULES, "docs/figures/ablation-rules.png", _ablation_rules_data, _ablation_rules_draw))

# --- real preferences (issue 41: docs/housekeep.md) ----------------------------------------------------------------

#: the 3-seed Housekeep study (``reproduce.py env='housekeep_bathroom,housekeep_kitchen' seeds=[0,1,2]``), a seed each
HOUSEKEEP_SEEDS = ("housekeep-seed0", "housekeep-seed1", "housekeep-seed2")
#: the blocks of the report's section "Real preferences against the paper's population" that the page shows
HOUSEKEEP_BLOCKS = ("spread", "index", "index_verdict", "fit", "references", "claims", "discussion")
#: the switch episode of the study's adaptation (``adapt.switch_episode`` at the quick scale)
HOUSEKEEP_SWITCH_AFTER = 10
_housekeep_made: dict[tuple, dict[str, str]] = {}


def housekeep_blocks(evidence: Sequence[Evidence]) -> dict[str, str]:
    """Every block of the report's Housekeep section, from the seeds' committed result files (made once per
    evidence: the blocks share the annotation statistics)."""
    key = tuple((e.name, json.dumps(e.source["files"], sort_keys=True)) for e in evidence)
    if key not in _housekeep_made:
        per_seed = {int(e.name.rsplit("seed", 1)[1]): results_from_files(e.tables) for e in evidence}
        zero_shot = rows_of(seeds_over({s: t["zero_shot"] for s, t in per_seed.items()}, ZERO_SHOT_KEY,
                                       {**INTERVALS, "regret": None}))
        adaptation = rows_of(seeds_over({s: t["adaptation"] for s, t in per_seed.items()}, ADAPT_KEY, dict(INTERVALS)))
        _housekeep_made[key] = section_blocks(per_seed, zero_shot, adaptation, HOUSEKEEP_SWITCH_AFTER, start_claim,
                                              tracking_claim, switch_claim, rows_of)
    return _housekeep_made[key]


for _block in HOUSEKEEP_BLOCKS:
    DOCS_TABLES.register(f"housekeep-{_block}",
                         DocsTable(HOUSEKEEP_SEEDS, lambda evidence, block=_block: housekeep_blocks(evidence)[block]))

# --- pages ------------------------------------------------------------------------------------------------------

def pages(root: str | Path) -> list[Path]:
    """Every page that may hold generated blocks: the README and docs/'s markdown (not the evidence)."""
    root = Path(root)
    found = [root / p for p in PAGES if (root / p).is_file()]
    found += sorted(p for p in (root / "docs").rglob("*.md") if EVIDENCE_DIR.name not in p.relative_to(root / "docs").parts)
    return found


def _loaded(root: Path, spec: EvidenceSpec, cache: dict) -> list[Evidence]:
    """The evidence of ``spec``, one :class:`Evidence` per seed (loaded once per name)."""
    out = []
    for item in spec:
        names = (item,) if isinstance(item, str) else tuple(item)
        for name in names:
            if name not in cache:
                cache[name] = load_evidence(root, name)
        out.append(cache[names[0]] if len(names) == 1 else merge([cache[n] for n in names]))
    return out


def render_table(root: str | Path, name: str, cache: dict | None = None) -> str:
    """The block body of table ``name``: the table and its provenance line."""
    table = DOCS_TABLES[DOCS_TABLES.check(name, "docs-table marker")]
    evidence = _loaded(Path(root), table.evidence, {} if cache is None else cache)
    return wrapped(f"{table.render(evidence).rstrip()}\n\n{provenance(evidence)}\n")


def wrapped(text: str, width: int = WRAP) -> str:
    """``text`` with its prose lines (paragraphs, list items) folded at ``width``, as markdown renders them the
    same; table rows stay whole."""
    out = []
    for line in text.split("\n"):
        if len(line) <= width or line.startswith("|"):
            out.append(line)
        else:
            indent = "  " if line.startswith("- ") else ""
            out.append(textwrap.fill(line, width, subsequent_indent=indent, break_long_words=False,
                                     break_on_hyphens=False))
    return "\n".join(out)


def regenerate_page(root: str | Path, text: str, where: str, cache: dict | None = None) -> str:
    """``text`` with every generated block rewritten; markers that do not pair up are an error naming ``where``."""
    cache = {} if cache is None else cache
    markers = OPENING.findall(text)
    pairs = len(BLOCK.findall(text))
    if len(markers) != 2 * pairs:
        raise ConfigError(f"{where}: docs-table markers must come in pairs (<!-- docs-table: NAME --> ... "
                          f"<!-- /docs-table: NAME -->); found {len(markers)} markers, {pairs} pairs")
    return BLOCK.sub(lambda m: m.group(1) + render_table(root, m.group("name"), cache) + m.group(4), text)


def save_png(fig, path: Path, data: dict) -> Path:
    """Write ``fig`` atomically, recording the digest of ``data`` (what it shows) in the PNG."""
    plt = pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    fig.savefig(tmp, dpi=110, metadata={DIGEST_KEY: digest(data)})
    plt.close(fig)
    os.replace(tmp, path)
    return path


def digest(data: dict) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()


def png_digest(path: Path) -> str | None:
    """The digest a generated PNG recorded (its text chunk), or None."""
    with Image.open(path) as image:
        return image.text.get(DIGEST_KEY)


@dataclass(frozen=True)
class Stale:
    """A page block or a figure that disagrees with its evidence."""

    where: str
    what: str


def update(root: str | Path, check: bool = False) -> list[Stale]:
    """Regenerate every block of every page and every figure (``check``: write nothing); what differed."""
    root = Path(root)
    cache: dict = {}
    stale = []
    for page in pages(root):
        where = page.relative_to(root).as_posix()
        text = page.read_text()
        new = regenerate_page(root, text, where, cache)
        if new != text:
            before = {m.group("name"): m.group("body") for m in BLOCK.finditer(text)}
            after = {m.group("name"): m.group("body") for m in BLOCK.finditer(new)}
            for name in after:
                if before.get(name) != after[name]:
                    stale.append(Stale(where, f"table {name}"))
            if not check:
                write_text(page, new)
    for name, figure in DOCS_FIGURES.items():
        path = root / figure.path
        data = figure.data(_loaded(root, figure.evidence, cache))
        if not path.is_file() or png_digest(path) != digest(data):
            stale.append(Stale(figure.path, f"figure {name}"))
            if not check:
                figure.draw(data, path)
    return stale
