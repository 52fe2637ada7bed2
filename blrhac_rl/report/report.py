"""``report.md``: the tables and figures of a reproduction, the paper's numbers beside ours, every claim judged
(over seeds when there are several), and where we differ from the paper, by how much and why (with the
experiment that shows it). Built from the result CSVs only, so it can be rebuilt from a finished out_dir."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

from ..agents.methods import METHODS
from ..training.logger import Loggers
from . import paper
from .asking import ASKING_METRICS, asking_markdown
from .fidelity import (
    AUTHORS, OURS, authors_switch_markdown, fidelity_markdown, first_label_markdown, protocol_of, rows_of,
    stationary_attribution_markdown, switch_attribution_markdown, whole_protocols,
)
from .headline import PADDING, headline_cells, headline_markdown
from .figures import adaptation_figures
from .housekeep import real_preferences_markdown
from .seeds import INTERVALS, judged, over_seeds
from .table1 import claims_over_seeds, first_loss_rows, paper_markdown, table1_markdown
from .tables import markdown_table, read_csv, write_csv, write_text

#: what each seed folder holds (name -> file); the report reads these only
RESULT_FILES = {
    "zero_shot": "zero_shot.csv", "adaptation": "adaptation.csv", "switch": "adaptation_switch.csv",
    "compute": "compute.csv", "sweep": "ot_lr_sweep.csv", "population": "evidence_population.csv",
    "alpha": "evidence_linear_alpha.csv", "authors_switch": "evidence_authors_switch.csv",
    "asking_summary": "asking_summary.csv", "precision_sweep": "precision_sweep.csv",
}
ZERO_SHOT_KEY = ("protocol", "env", "backbone", "head", "split", "regime")
ADAPT_KEY = ("protocol", "env", "split", "setting", "method", "episode")
SWITCH_KEY = ("protocol", "env", "split", "method")


def load_results(out_dir: str | Path) -> dict[str, list[dict]]:
    """Every result table of one seed's folder (missing files give empty tables)."""
    out_dir = Path(out_dir)
    return results_from_files({f: read_csv(out_dir / f) for f in RESULT_FILES.values() if (out_dir / f).is_file()})


def results_from_files(files: Mapping[str, list[dict]]) -> dict[str, list[dict]]:
    """:func:`load_results` of rows already read, by file name (committed evidence: ``report.docs_tables``)."""
    tables = {name: list(files.get(f, [])) for name, f in RESULT_FILES.items()}
    for name in ("zero_shot", "adaptation", "switch"):  # older CSVs have no protocol column: theirs is ours
        tables[name] = [{**r, "protocol": protocol_of(r)} for r in tables[name]]
    # the agents' own curves; the rows with asking (ask_epsilon set) are reported from asking_summary.csv
    tables["adaptation"] = [r for r in tables["adaptation"] if not r.get("ask_epsilon")]
    tables["zero_shot"] = first_loss_rows(tables["zero_shot"])  # the paper's Table 1: each model's first loss
    return tables


def _acc(rows, env, split, setting, method, episode):
    for r in rows:
        if (r["env"], r["split"], r["setting"], r["method"], int(r["episode"])) == (env, split, setting, method, episode):
            return float(r["accuracy"])
    return None


def _envs(rows) -> list[str]:
    return list(dict.fromkeys(r["env"] for r in rows))


def start_claim(rows: Sequence[dict], split: str = "test") -> tuple[bool | None, str]:
    """BLR-HAC and the Online Transformer start above Linear, and the gap grows with env size. With one env the
    second part cannot be checked, so the claim is not checkable (None), as the Table 1 claim of a growing gap;
    the evidence still says whether they start above Linear there."""
    gaps, lines, ok = [], [], True
    for env in _envs(rows):
        lin = _acc(rows, env, split, "stationary", "linear", 1)
        bl = _acc(rows, env, split, "stationary", "blrhac", 1)
        ot = _acc(rows, env, split, "stationary", "online_transformer", 1)
        if None in (lin, bl, ot):
            return None, "needs linear, blrhac and online_transformer stationary rows"
        ok = ok and bl > lin and ot > lin
        gaps.append(min(bl, ot) - lin)
        lines.append(f"{env}: episode 1 Linear {lin:.3f}, BLR-HAC {bl:.3f}, Online Transformer {ot:.3f}")
    if not gaps:
        return None, "no stationary rows"
    text = "; ".join(lines)
    if len(gaps) == 1:
        return None, text + (f" (they start above Linear: {'yes' if ok else 'no'}; whether the gap grows with env size "
                             "needs several envs, e.g. env=all)")
    grows = all(b > a for a, b in zip(gaps, gaps[1:]))
    text += f"; gap (smaller of the two minus Linear) {', '.join(f'{g:+.3f}' for g in gaps)}"
    text += " — grows with env size" if grows else " — does not grow monotonically with env size"
    return ok and grows, text


#: "a tiny fraction of the update compute": BLR-HAC's update FLOPs (applied densely, O x L) against the Online
#: Transformer's at least a tenth of the ratio the paper states for the env (its 2 O L against ~400 M: ~10^6-10^7),
#: i.e. within an order of magnitude of the paper's own ratio.
PAPER_RATIO_SHARE = 0.1


def _number(value) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return None if math.isnan(v) else v


def tracking_claim(rows: Sequence[dict], compute: Sequence[dict], split: str = "test", tolerance: float = 0.05):
    """BLR-HAC tracks the Online Transformer (mean |difference| over the scored episodes <= tolerance) at a tiny
    fraction of the update compute: the Online Transformer's update FLOPs over BLR-HAC's (applied densely) at least
    :data:`PAPER_RATIO_SHARE` of the paper's ratio for the env (``compute.csv``'s ``paper_flops_update``). The
    update latency ratio is given beside it, not judged: at batch 1 BLR-HAC's update is bound by Python's
    overhead, not by its 2 O L FLOPs."""
    lines, ok = [], True
    episodes = [e for e in sorted({int(r["episode"]) for r in rows}) if e >= 1]
    for env in _envs(rows):
        diffs = []
        for episode in episodes:
            bl = _acc(rows, env, split, "stationary", "blrhac", episode)
            ot = _acc(rows, env, split, "stationary", "online_transformer", episode)
            if bl is None or ot is None:
                return None, "needs blrhac and online_transformer stationary rows"
            diffs.append(bl - ot)
        mean_abs = sum(abs(d) for d in diffs) / len(diffs)
        c = {r["method"]: r for r in compute if r["env"] == env}
        if "blrhac" not in c or "online_transformer" not in c:
            return None, "needs compute rows of blrhac and online_transformer"
        ours = [_number(c["online_transformer"].get("flops_update")), _number(c["blrhac"].get("flops_update_dense"))]
        theirs = [_number(c["online_transformer"].get("paper_flops_update")), _number(c["blrhac"].get("paper_flops_update"))]
        if None in ours + theirs or not ours[1] or not theirs[1]:
            return None, "needs compute.csv's update FLOPs (flops_update, flops_update_dense, paper_flops_update)"
        ratio, paper_ratio = ours[0] / ours[1], theirs[0] / theirs[1]
        lat_ratio = float(c["online_transformer"]["latency_update_us"]) / max(float(c["blrhac"]["latency_update_us"]), 1e-9)
        ok = ok and mean_abs <= tolerance and ratio >= PAPER_RATIO_SHARE * paper_ratio
        lines.append(
            f"{env}: mean |BLR-HAC − OT| {mean_abs:.3f} (signed {sum(diffs) / len(diffs):+.3f}), update FLOPs ratio "
            f"{ratio:.1e} (the paper's {paper_ratio:.1e}), update latency ratio {lat_ratio:,.0f}×"
        )
    if not lines:
        return None, "no stationary rows"
    return ok, "; ".join(lines) + (f" (tracking: mean gap ≤ {tolerance}; a tiny fraction: the FLOPs ratio at least "
                                   f"{PAPER_RATIO_SHARE:g} × the paper's)")


#: the paper's three methods, each needed by its adaptation claims
PAPER_METHODS = tuple(m for m in METHODS.names() if METHODS[m].group == "paper")


def switch_claim(
    summary: Sequence[dict], split: str = "test", switch_after: int = 10, column: str = "drop"
) -> tuple[bool | None, str]:
    """At the switch BLR-HAC drops least (by ``column``: ``drop``, or ``drop_authors``, the authors' number) of
    the paper's three methods; not checkable (None) without every one of them."""
    lines, ok = [], True
    if column != "drop" and any(r.get(column) in ("", None) for r in summary):
        return None, f"needs {column} (adaptation_switch.csv made before it existed)"
    for env in _envs(summary):
        drops = {r["method"]: float(r[column]) for r in summary if r["env"] == env and r["split"] == split
                 and r["method"] in PAPER_METHODS}
        if set(drops) != set(PAPER_METHODS):
            return None, f"needs nonstationary rows of {', '.join(PAPER_METHODS)}"
        ok = ok and min(drops, key=drops.get) == "blrhac"
        lines.append(f"{env}: drop {switch_after}→{switch_after + 1} " + ", ".join(f"{m} {d:+.3f}" for m, d in drops.items()))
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


def _ci(row, metric="accuracy") -> str:
    low, high = INTERVALS[metric]
    return f"{_fmt(row[metric])} [{_fmt(row[low])}, {_fmt(row[high])}]"


def _mean_over_episodes(rows, env, split, setting, method) -> float | None:
    values = [float(r["accuracy"]) for r in rows if (r["env"], r["split"], r["setting"], r["method"]) ==
              (env, split, setting, method) and int(r["episode"]) >= 1]
    return sum(values) / len(values) if values else None


#: below this mean of ours − paper over the prior cells, the report says why our prior heads score lower
PRIOR_GAP = -0.03
#: where the findings this run does not measure are set out, each table generated from committed evidence
DOCS_PAGE = "`docs/reproduction.md`"


def prior_heads_lines(mean_gap: float, headline: Sequence[dict]) -> list[str]:
    """Why our prior heads differ from the paper's: from this run's headline cells when it has them (the
    authors' protocol and their padding alone), else a pointer to where it was measured."""
    if mean_gap >= PRIOR_GAP:
        return []
    lines = []
    if headline:
        padding = [c[PADDING][0] - c[OURS][0] for c in headline]
        rest = [c[AUTHORS][0] - c[PADDING][0] for c in headline]
        closer = sum(abs(c[AUTHORS][0] - c["paper"]) < abs(c[OURS][0] - c["paper"]) for c in headline)
        lines.append(
            f"  - Our prior heads score below the paper's. This run measured why (the headline above): the authors' "
            f"protocol is closer to the paper in {closer} of its {len(headline)} cells; their history padding alone "
            f"moves them by {sum(padding) / len(padding):+.3f} on average, their rack and θ loss on top by "
            f"{sum(rest) / len(rest):+.3f}."
        )
    else:
        lines.append(
            "  - Our prior heads score below the paper's. This run did not measure why (`headline=false`): the "
            f"authors' protocol, cell by cell and option by option, is in {DOCS_PAGE}."
        )
    lines.append(
        "  - Not run here: whether the training budget is the cause. The scale curve (`recipes/scale_curve.py`) "
        f"retrains these cells with 4x the steps, the paper's data and a wider model; its committed run is in {DOCS_PAGE}, "
        "\"Is quick scale the cause?\"."
    )
    return lines


def linear_sweep_line(alpha: Sequence[dict]) -> str:
    """The Linear learning-rate sweep (``evidence_linear_alpha.csv``): whether any alpha changed a decision."""
    by_env: dict[str, list[dict]] = {}
    for r in alpha:
        by_env.setdefault(r["env"], []).append(r)
    parts, every = [], True
    for env, rows in by_env.items():
        same = all(str(r["same_decisions_as_first"]) == "True" for r in rows)
        every = every and same
        accs = ", ".join(f"α={float(r['lr']):g}: {float(r['accuracy']):.3f}" for r in rows[:3])
        parts.append(f"{env} ({accs}; identical decisions: {'yes' if same else 'no'})")
    alphas = ", ".join(dict.fromkeys(f"{float(r['lr']):g}" for r in alpha))
    if every:
        return ("- **The Linear learning-rate sweep changes nothing.** From θ̂ = 0 the perceptron keeps θ̂ = α × (a sum "
                f"of ±1 updates) and the argmax ignores that positive scale, so α ∈ {{{alphas}}} (the paper's sweep) "
                "gives the same decisions: " + "; ".join(parts) + ".")
    return ("- **The Linear learning-rate sweep changes Linear's decisions here**: α ∈ {" + alphas + "} does not give "
            "the same decisions in every env (the scale argument holds for the perceptron from θ̂ = 0 only): "
            + "; ".join(parts) + ".")


def differences_markdown(
    zero_shot: Sequence[dict], population: Sequence[dict], alpha: Sequence[dict], headline: Sequence[dict] = (),
    every_protocol: Sequence[dict] = (),
) -> list[str]:
    """Where we differ from the paper: Table 1 cell by cell (``zero_shot``: ours), and the experiments that explain
    it (``headline``: :func:`~.headline.headline_cells` of the run, when it has them; ``every_protocol``: Table 1
    under every protocol the run scored)."""
    lines = []
    cells = []
    for r in zero_shot:
        if r["split"] != "test" or r["regime"] != "zero_shot":
            continue
        theirs = paper.table1(r["env"], r["backbone"], r["head"])
        if theirs is not None:
            cells.append((r["env"], r["backbone"], r["head"], float(r["accuracy_choice"]), theirs))
    def heads_line(head: str) -> list[str]:
        diffs = [(e, b, o - t) for e, b, h, o, t in cells if h == head]
        if not diffs:
            return []
        mean = sum(d for *_, d in diffs) / len(diffs)
        worst = max(diffs, key=lambda x: abs(x[2]))
        return [f"- **{head.replace('_', '-')} heads**: ours − paper averages {mean:+.3f} over {len(diffs)} cells "
                f"(largest {worst[2]:+.3f}, {worst[0]} {worst[1]})."]

    if cells:
        lines += heads_line("no_prior")
        means = {(r["env"]): float(r["accuracy_choice"]) for r in zero_shot if r["backbone"] == "population_mean"
                 and r["split"] == "test" and r["regime"] == "zero_shot"}
        no_prior = {}
        for e, b, h, o, t in cells:
            if h == "no_prior":
                no_prior.setdefault(e, []).append((o, t))
        for env, pairs in no_prior.items():
            if env not in means:
                continue
            ours = sum(o for o, _ in pairs) / len(pairs)
            theirs = sum(t for _, t in pairs) / len(pairs)
            text = (f"  - {env}: our no-prior heads average {ours:.3f}; the fixed population-mean policy (one θ for "
                    f"everybody, no inference about the person) scores {means[env]:.3f} on the same decisions; the "
                    f"paper's no-prior heads average {theirs:.3f}. ")
            if theirs < means[env] - 0.05:
                text += ("The paper's fall below even that fixed policy in our populations, so the most likely cause "
                         "of the gap is that theirs did not learn the population prior.")
            elif abs(theirs - means[env]) <= 0.05:
                text += (f"The paper's sit at what that fixed policy scores in our populations, ours "
                         f"{ours - means[env]:+.3f} above it: ours also infer the person from the episode's earlier "
                         "corrections.")
            else:
                text += "The paper's sit above the population-mean policy too."
            lines.append(text)
        if no_prior and not any(protocol_of(r) == AUTHORS and r["head"] == "no_prior" for r in every_protocol):
            lines.append(
                "  - Not run here: the no-prior heads under the authors' protocol, where their rack, their unmasked "
                f"head and their padding together bring these cells to the paper's ({DOCS_PAGE}, from its committed "
                "evidence; `protocol=both` runs it)."
            )
        lines += heads_line("prior")
        prior = [(o, t) for e, b, h, o, t in cells if h == "prior"]
        if prior:
            lines += prior_heads_lines(sum(o - t for o, t in prior) / len(prior), headline)
    if population:
        by_env: dict[str, list[float]] = {}
        for r in population:
            by_env.setdefault(r["env"], []).append(float(r["margin"]))
        lines.append(
            "- **How far is `test_far`?** The far mode's mean distance to the other modes exceeds the next-farthest "
            "mode's by " + ", ".join(f"{env} {100 * sum(v) / len(v):.1f}%" for env, v in by_env.items())
            + " (mean over seeds, `evidence_population.csv`). Where that margin is small, far people are barely "
            "farther than the rest, so `test_far` cannot show a large out-of-distribution gap there."
        )
    if alpha:
        lines.append(linear_sweep_line(alpha))
    return lines


def write_report(
    out_dir: str | Path,
    per_seed: Mapping[int, Mapping[str, Sequence[dict]]],
    header: str = "",
    logger=None,
    switch_after: int = 10,
    decisions: Mapping[str, int] | None = None,
    config: Mapping | None = None,
) -> Path:
    """report.md (+ the tables over seeds and the figures) in ``out_dir`` from every seed's result tables;
    ``decisions``: each env's decisions per episode (N), which the ceiling of the authors' first-label leak reads;
    ``config``: the reproduction's whole config, which its wandb run records."""
    out_dir = Path(out_dir)
    seeds = list(per_seed)
    several = len(seeds) > 1
    table = lambda name: {s: per_seed[s][name] for s in seeds}  # noqa: E731
    every_protocol = over_seeds(table("zero_shot"), ZERO_SHOT_KEY, {m: INTERVALS[m] for m in INTERVALS} | {"regret": None})
    zero_shot = rows_of(every_protocol)
    every_adaptation = over_seeds(table("adaptation"), ADAPT_KEY, dict(INTERVALS) | {"accuracy_authors": None, "accuracy_first": None})
    every_switch = over_seeds(table("switch"), SWITCH_KEY, {c: None for c in ("before_switch", "after_switch", "drop",
                                                                              "final", "recovery", "same_mode_share",
                                                                              "drop_authors")})
    adaptation, switch = rows_of(every_adaptation), rows_of(every_switch)
    compute = per_seed[seeds[0]]["compute"]
    interval = "95% CI over seeds" if several else "95% CI over people"
    if several:
        write_csv(out_dir / "zero_shot_seeds.csv", every_protocol, list(every_protocol[0]) if every_protocol else [])
        write_csv(out_dir / "adaptation_seeds.csv", every_adaptation, list(every_adaptation[0]) if every_adaptation else [])
        write_csv(out_dir / "adaptation_switch_seeds.csv", every_switch, list(every_switch[0]) if every_switch else [])
    settings = [s for s in ("stationary", "nonstationary") if any(r["setting"] == s for r in adaptation)]
    figures = adaptation_figures(every_adaptation, settings, out_dir, switch_after, keep_existing=not several)

    parts = ["# BLR-HAC reproduction report", "", header, ""]
    parts += headline_markdown(every_protocol, interval)
    if several:
        parts += [f"{len(seeds)} seeds, each a whole reproduction (population, data, models, protocols) in `seed<k>/`. "
                  "Every number below is the mean over seeds with a 95% t-interval over the seeds' values; per-person "
                  "intervals are in each seed's folder.", ""]
    parts += ["## Zero-shot coordination (Table 1) beside the paper", "",
              "Test people, first episode, no-prior / prior. The paper's zero-shot metric skips the forced last "
              "placement (one location left), so ours here is `accuracy_choice` (decisions with ≥ 2 vacant locations)"
              + (", mean over seeds." if several else "."), "", paper_markdown(zero_shot), ""]
    parts += [f"All decisions (`accuracy`), test people, first episode [{interval}]:", "",
              table1_markdown(zero_shot, "test", "zero_shot"), "", "Far-mode people (`test_far`), first episode:", "",
              table1_markdown(zero_shot, "test_far", "zero_shot"), ""]
    parts += ["### Claims", "", claims_over_seeds({s: rows_of(per_seed[s]["zero_shot"]) for s in seeds}), ""]
    fidelity = fidelity_markdown(every_protocol)
    if fidelity:
        parts += ["### Table 1 under the authors' protocol (issue 16)", "", fidelity, ""]
    if rows_of(whole_protocols(every_protocol), AUTHORS):
        parts += ["Claims under the authors' protocol:", "",
                  claims_over_seeds({s: rows_of(per_seed[s]["zero_shot"], AUTHORS) for s in seeds}), ""]
    final_episode = max((int(r["episode"]) for r in adaptation), default=0)
    warmups = len({int(r["episode"]) for r in adaptation if int(r["episode"]) <= 0})
    parts += ["## Online adaptation (Figs 3–4)", "",
              f"Episodes 1–{final_episode} after {warmups} warm-up episode{'' if warmups == 1 else 's'} (the CSVs keep "
              f"them as episode ≤ 0); accuracy over all "
              f"decisions, as the paper's curves; bands: {interval}. BLR-HAC is the paper's warm-start schedule (ψ "
              "runs only during the warm-up, then the bilinear policy alone); the ablation (ψ once) and the extension "
              "(ψ every step: in-context adaptation by the transformer at a transformer forward per decision) are "
              "in their own figures.", ""]
    for name, path in figures.items():
        parts += [f"![{name}]({path.name})", ""]
    rows = []
    for env in _envs(adaptation):
        for method in dict.fromkeys(r["method"] for r in adaptation if r["env"] == env):
            for setting in settings:
                first = [r for r in adaptation if (r["env"], r["split"], r["setting"], r["method"], int(r["episode"]))
                         == (env, "test", setting, method, 1)]
                last = [r for r in adaptation if (r["env"], r["split"], r["setting"], r["method"]) == (env, "test", setting, method)
                        and int(r["episode"]) >= 1]
                if first and last:
                    final = max(last, key=lambda r: int(r["episode"]))
                    group = METHODS[method].group if method in METHODS else "?"
                    rows.append([env, setting, method, group, _ci(first[0]), _ci(final),
                                 _fmt(_mean_over_episodes(adaptation, env, "test", setting, method))])
    parts += [f"Test people, accuracy at episode 1 and {final_episode}, and the mean over episodes 1–{final_episode}:", "",
              markdown_table(["env", "setting", "method", "group", "episode 1", f"episode {final_episode}", f"mean 1–{final_episode}"], rows), ""]
    if switch:
        parts += [f"Switch (nonstationary, partners: {switch[0].get('switch') or '?'}): accuracy at episode "
                  f"{switch_after}, {switch_after + 1} and the last; `same-mode` is the share of people whose new "
                  "preference is of their own mode.", "",
                  markdown_table(["env", "split", "method", f"ep {switch_after}", f"ep {switch_after + 1}", "drop", "last",
                                  "recovery", "same-mode"],
                                 [[r["env"], r["split"], r["method"], _fmt(r["before_switch"]), _fmt(r["after_switch"]),
                                   _fmt(r["drop"]), _fmt(r["final"]), _fmt(r["recovery"]), _fmt(r["same_mode_share"])]
                                  for r in switch]), ""]
    sweep = [r for s in seeds for r in per_seed[s]["sweep"]]
    if sweep:
        chosen = {}
        for s in seeds:
            for r in per_seed[s]["sweep"]:
                if str(r["chosen"]) == "True":
                    loss = r.get("finetune_loss") or "bc_mean"
                    where = r["env"] if loss == "bc_mean" else f"{r['env']} under their loss (`{loss}`)"
                    chosen.setdefault(where, []).append(f"seed {s}: {float(r['ot_lr']):g}")
        grid = sorted({float(r["ot_lr"]) for r in sweep}, reverse=True)
        parts += [f"Online Transformer learning rate, chosen from the paper's sweep ({', '.join(f'{lr:g}' for lr in grid)}) "
                  "on the **eval** split (`ot_lr_sweep.csv`): " + "; ".join(f"{env} {', '.join(v)}" for env, v in chosen.items()) + ".", ""]
    parts += ["## Compute per decision and per update (batch 1, CPU)" + (f", seed {seeds[0]}" if several else ""), "",
              "A decision costs the bilinear policy plus, in the share `ψ share` of decisions that run one, a network "
              f"forward: amortised over the whole protocol ({warmups} warm-up + {final_episode} episodes). FLOPs from "
              "`torch.utils.flop_counter.FlopCounterMode` (matmuls only, so the bilinear rule counts 0 there — "
              "`dense` counts its O×L elementwise work). `paper` columns: the paper's text (inference ≈ O×L for both, "
              "update 2·O·L for BLR-HAC and ≈ 400 M for the Online Transformer).", "",
              markdown_table(["env", "method", "ψ share", "FLOPs/decision", "paper", "FLOPs/update", "dense", "paper",
                              "µs/decision", "µs policy p50", "µs policy p99", "µs ψ", "µs/update p50", "µs/update p99"],
                             [[r["env"], r["method"], _fmt(r["psi_share"]), _count(r["flops_decision"]),
                               _count(r["paper_flops_decision"]), _count(r["flops_update"]), _count(r["flops_update_dense"]),
                               _count(r["paper_flops_update"]), _count(r["latency_decision_us"]),
                               _count(r["latency_policy_us"]), _count(r["latency_policy_p99_us"]),
                               _count(r["latency_psi_us"]), _count(r["latency_update_us"]),
                               _count(r["latency_update_p99_us"])] for r in compute]), ""]
    parts += ["## The paper's adaptation claims", ""]
    protocols = [p for p in ("ours", "authors") if any(protocol_of(r) == p for r in every_adaptation)]
    for title, check in [
        ("BLR-HAC and the Online Transformer start above Linear, and the gap grows with env size.",
         lambda s, p: start_claim(rows_of(per_seed[s]["adaptation"], p))),
        (f"BLR-HAC tracks the Online Transformer over {final_episode} episodes at a tiny fraction of the update compute.",
         lambda s, p: tracking_claim(rows_of(per_seed[s]["adaptation"], p), per_seed[s]["compute"])),
        ("At the switch BLR-HAC drops least.",
         lambda s, p: switch_claim(rows_of(per_seed[s]["switch"], p), switch_after=switch_after)),
    ]:
        for protocol in protocols:
            verdict, evidence = judged([check(s, protocol) for s in seeds], seeds)
            under = "" if protocols == ["ours"] else f" (protocol {protocol})"
            parts += [f"**{title}**{under} **{verdict[0].upper() + verdict[1:]}.** {evidence}", ""]
    if "authors" in protocols:
        verdict, evidence = judged([switch_claim(rows_of(per_seed[s]["switch"], "authors"), switch_after=switch_after,
                                                 column="drop_authors") for s in seeds], seeds)
        parts += [f"**At the switch BLR-HAC drops least** (protocol authors, scored as their evaluators score: "
                  f"`accuracy_authors`, BLR-HAC and Linear by their rolling window, issue 16 fact 5) "
                  f"**{verdict[0].upper() + verdict[1:]}.** {evidence}", ""]
    if "authors" in protocols:
        parts += ["Under the authors' protocol: figures `adaptation_<setting>_authors.png`; every protocol's curves "
                  "and switch drops, each option alone included, are in `adaptation.csv` and `adaptation_switch.csv` "
                  "(`protocol` column).", ""]
    for attribution in (stationary_attribution_markdown(every_adaptation), switch_attribution_markdown(every_switch)):
        if attribution:
            parts += [attribution, ""]
    first_label = first_label_markdown(every_adaptation, decisions or {}, switch_after)
    if first_label and "authors" in protocols:
        parts += [first_label, ""]
    evidence = [r for s in seeds for r in per_seed[s].get("authors_switch", [])]
    if evidence:
        parts += ["**The switch under the authors' switching evaluator's settings** (`evidence_authors_switch.csv`: "
                  "α = 1, their warm start = sum of ψ's outputs / (decisions − 1) with no step in the warm-up, and "
                  "both; issue 16, facts 3 and 6; mean over seeds):", "",
                  *authors_switch_markdown(evidence, [r for s in seeds for r in per_seed[s]["switch"]]), ""]
    asking = over_seeds(table("asking_summary"), ("env", "split", "setting", "method", "ask_epsilon"),
                        {m: None for m in ASKING_METRICS}) if all(per_seed[s].get("asking_summary") for s in seeds) else []
    parts += asking_markdown(asking, [r for s in seeds for r in per_seed[s].get("precision_sweep", [])])
    parts += real_preferences_markdown(per_seed, zero_shot, adaptation, switch_after, start_claim, tracking_claim, switch_claim, rows_of)
    parts += ["## Where we differ from the paper, and why", ""]
    parts += differences_markdown(
        zero_shot, [r for s in seeds for r in per_seed[s]["population"]], [r for s in seeds for r in per_seed[s]["alpha"]],
        headline_cells(every_protocol), every_protocol,
    ) or ["(no paper env in this run)"]
    parts += ["", "Protocol notes (from the authors' `evaluators.py`): their online evaluator replays stored test "
              "episodes, so the person's corrections do not depend on the robot's placements; ours are live simulated "
              "people whose corrections do not depend on them either, so the two agree. Their stationary evaluator "
              "keeps θ̂ per step index of the episode (θ̂ used at step i is updated only by corrections at step i; "
              "`authors_theta_index`) and reloads it only every second person (`authors_stationary_schedule`); ours "
              "is one θ̂ per person, as the paper's text describes, each person from the pretrained ψ. Their online "
              "fine-tuning (the Online Transformer's, their stationary warm start's) sums an unmasked cross-entropy "
              "over the buffered decisions in train mode (`authors_finetune_loss`); ours averages the masked one in "
              "eval mode, each loss with the learning rate its own sweep on eval chose. Their θ head is pretrained with "
              "that same summed, unmasked loss against this and the episode's later corrections "
              "(`authors_theta_loss`); ours with the masked BC loss of the current decision.", ""]
    path = write_text(out_dir / "report.md", "\n".join(parts))
    if logger is not None:
        loggers = Loggers(logger.role("report"), out_dir, f"report-{out_dir.name}", config=dict(config or {}))
        for name, rows_ in (("report/zero_shot", zero_shot), ("report/adaptation", adaptation), ("report/compute", compute)):
            if rows_:
                columns = list(rows_[0])
                loggers.log_table(name, columns, [[r.get(c) for c in columns] for r in rows_])
        for name, fig in figures.items():
            loggers.log_image(f"report/{name}", fig)
        loggers.close()
    return path
