"""The report's section "Real preferences against the paper's population": what the Housekeep rankings are like
(per-object entropy, majority share, effective number of modes; whether annotation index j is one person), side
by side with the paper's synthetic population, and the paper's claims judged on the Housekeep presets.

Everything here reads the shipped annotations, the populations (cheap to rebuild) and the result rows only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
import torch

from ..housekeep import (
    HOUSEKEEP_ROOMS, Annotations, first_choices, fit_rank_utility, load_annotations, rank_loglik, receptacles, room_ranks,
)
from ..population import make_population
from ..presets import load_preset
from ..seeding import generator
from .seeds import judged
from .table1 import table1_claims
from .tables import markdown_table

#: the synthetic presets the section compares the rankings with
SYNTHETIC = ("small", "medium", "large")
#: permutations per test of annotation index j (the null: index j shuffled within every object)
PERMUTATIONS = 1000


def choice_stats(first: np.ndarray, num_locations: int) -> dict[str, float]:
    """Per-object spread of first choices ``first`` (O, P) over P people, averaged over the objects: entropy in
    bits, the majority's share, the effective number of modes 2**entropy (Hill's number of order 1), and the
    number of distinct first choices."""
    entropy, majority, distinct = [], [], []
    for row in first:
        row = row[row >= 0]
        p = np.bincount(row, minlength=num_locations) / len(row)
        q = p[p > 0]
        entropy.append(float(-(q * np.log2(q)).sum()))
        majority.append(float(p.max()))
        distinct.append(len(q))
    h = np.asarray(entropy)
    return {"entropy_bits": float(h.mean()), "majority_share": float(np.mean(majority)),
            "effective_modes": float((2 ** h).mean()), "distinct": float(np.mean(distinct))}


def cross_object_accuracy(onehot: np.ndarray, weights=(0.0, 1.0, 2.0, 4.0, 8.0, 16.0)) -> tuple[float, float]:
    """How well a person's first choice of an object is predicted from the other people's first choices of it:
    by their majority (weight 0), and with each other person's vote weighted by exp(w x the share of the other
    objects on which the two chose alike) (the best w of the grid: people who agree elsewhere agree here if
    people are people across objects). ``onehot`` (O, P, L) first choices; leave-one-out over people and objects."""
    o, p, _ = onehot.shape
    agree = np.einsum("opl,oql->opq", onehot, onehot)  # (O, P, P)
    elsewhere = (agree.sum(0, keepdims=True) - agree) / max(o - 1, 1)
    target = onehot.argmax(-1)
    out = []
    for w in weights:
        vote = np.exp(w * elsewhere)
        vote[:, np.arange(p), np.arange(p)] = 0.0  # not one's own vote
        scores = np.einsum("opq,oql->opl", vote, onehot) + 1e-9 * onehot.mean(1, keepdims=True)
        out.append(float((scores.argmax(-1) == target).mean()))
    return out[0], max(out)


def _groups(first: np.ndarray, size: int) -> list[np.ndarray]:
    """``first`` (O, P) cut into the groups of ``size`` people (the Housekeep objects have 10 annotators each)."""
    return [first[:, i:i + size] for i in range(0, first.shape[1] - size + 1, size)]


def _stats(first: np.ndarray, num_locations: int, group: int) -> dict[str, float]:
    """:func:`choice_stats` and :func:`cross_object_accuracy` of ``first`` (O, P), averaged over groups of
    ``group`` people, so that populations of different sizes compare as 10 annotators per object do."""
    rows = []
    for part in _groups(first, group):
        onehot = np.eye(num_locations)[part]
        majority, person = cross_object_accuracy(onehot)
        rows.append({**choice_stats(part, num_locations), "acc_majority": majority, "acc_person": person})
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"groups": len(rows)}


def synthetic_stats(preset: str, seed: int = 0, group: int = 10) -> dict[str, float]:
    """:func:`_stats` of the train people of a modes preset: each person's first choice for an object is the
    location of its largest theta (where the paper's person puts it when every location is free)."""
    preset_ = load_preset(preset)
    theta = make_population(preset_, seed)["train"].theta  # (P, O, L)
    return _stats(theta.argmax(-1).T.numpy(), preset_.num_locations, group)


def room_stats(data: Annotations, room: str, objects: Sequence[str] | None = None) -> dict[str, float]:
    """:func:`_stats` of the annotations over ``room``'s receptacles (``objects``: the preset's, else every object
    all of whose annotators place it somewhere in the room), and the correct-set size."""
    places = receptacles(data, room)
    ranks = room_ranks(data, room, data.objects, places)
    if objects is None:
        keep = np.flatnonzero((ranks > 0).any(-1).all(1))
    else:
        keep = [data.object_index(o) for o in objects]
    ranks = ranks[keep]
    correct = (ranks > 0).sum(-1)
    return {**_stats(first_choices(ranks), len(places), ranks.shape[1]), "objects": len(keep), "locations": len(places),
            "correct_median": float(np.median(correct)), "correct_mean": float(correct.mean())}


@dataclass(frozen=True)
class IndexTest:
    """Whether annotation index j is one person across the objects of a room: each statistic against its null
    (j shuffled within every object, ``PERMUTATIONS`` times)."""

    room: str
    objects: int
    size_corr: float  #: same-index correlation between two objects of the (within-object standardised) number of correct places
    size_z: float
    size_p: float
    choice_cos: float  #: same-index mean cosine between two objects' first-choice deviations (one-hot - object mean)
    choice_null: float
    choice_z: float
    choice_p: float
    acc_majority: float  #: a held-out annotation's first choice predicted by the object's other annotations' majority
    acc_person: float  #: ... with their votes weighted by how often each index agrees with j on the other objects
    acc_shuffled: float  #: the same with index j shuffled within every object (mean of 20 shuffles)


def _shuffle(values: np.ndarray, gen: torch.Generator) -> np.ndarray:
    order = torch.rand(values.shape[:2], generator=gen).argsort(1).numpy()
    return np.take_along_axis(values, order.reshape(order.shape + (1,) * (values.ndim - 2)), 1)


def _same_index(x: np.ndarray) -> float:
    """Mean inner product of x[o, j] and x[o', j] over o != o' (x: (O, J, D))."""
    o, j = x.shape[:2]
    return float(((x.sum(0) ** 2).sum() - (x ** 2).sum()) / (j * o * (o - 1)))


def _permutation(x: np.ndarray, gen: torch.Generator) -> tuple[float, float, float, float]:
    observed = _same_index(x)
    null = np.array([_same_index(_shuffle(x, gen)) for _ in range(PERMUTATIONS)])
    p = (1 + (null >= observed).sum()) / (PERMUTATIONS + 1)
    spread = null.std()
    return observed, float(null.mean()), float((observed - null.mean()) / spread) if spread > 0 else 0.0, float(p)


def index_test(data: Annotations, room: str, seed: int = 0) -> IndexTest:
    """:class:`IndexTest` of ``room`` over the objects all of whose annotators place them there."""
    ranks = room_ranks(data, room, data.objects, receptacles(data, room))
    ranks = ranks[(ranks > 0).any(-1).all(1)]
    gen = generator(seed, "report", "housekeep", "index", room)
    size = (ranks > 0).sum(-1).astype(float)
    spread = size.std(1, keepdims=True)
    z = np.where(spread > 0, (size - size.mean(1, keepdims=True)) / np.where(spread > 0, spread, 1), 0.0)
    size_corr, _, size_z, size_p = _permutation(z[..., None], gen)
    onehot = (ranks == 1).astype(float)
    dev = onehot - onehot.mean(1, keepdims=True)
    norm = np.linalg.norm(dev, axis=-1, keepdims=True)
    dev = np.where(norm > 0, dev / np.where(norm > 0, norm, 1), 0.0)
    cos, null, cos_z, cos_p = _permutation(dev, gen)
    majority, person = cross_object_accuracy(onehot)
    shuffled = float(np.mean([cross_object_accuracy(_shuffle(onehot, gen))[1] for _ in range(20)]))
    return IndexTest(room, len(ranks), size_corr, size_z, size_p, cos, null, cos_z, cos_p, majority, person, shuffled)


# ---- the section --------------------------------------------------------------------------------------------------

def _is_housekeep(env: str) -> bool:
    try:
        return load_preset(env).population.kind == "housekeep"
    except ValueError:  # a preset of another machine's path: not one of ours
        return False


def _fmt(v: float, digits: int = 2) -> str:
    return f"{v:.{digits}f}"


def spread_markdown(data: Annotations, envs: Sequence[str]) -> str:
    """Per-object entropy, majority share and effective number of modes: the Housekeep presets' objects (and
    every object of their rooms) beside the paper's synthetic populations."""
    rows = []
    for env in envs:
        preset = load_preset(env)
        room = preset.population.room
        for label, stats in ((f"{env} ({len(preset.object_names)} objects)", room_stats(data, room, preset.object_names)),
                             (f"{room}, every object placed there", room_stats(data, room))):
            rows.append([label, stats["locations"], stats["objects"],
                         f"{stats['correct_median']:.0f} ({stats['correct_mean']:.1f})", *_cells(stats)])
    for name in SYNTHETIC:
        preset = load_preset(name)
        rows.append([f"{name} (synthetic: train people of seed 0 in groups of 10)", preset.num_locations,
                     preset.num_objects, "—", *_cells(synthetic_stats(name))])
    return markdown_table(["population", "locations", "objects", "correct places: median (mean)",
                           "first-choice entropy (bits)", "majority share",
                           "effective modes", "distinct first choices", "acc. others' majority",
                           "acc. + who agrees elsewhere"], rows)


def _cells(stats: dict[str, float]) -> list[str]:
    return [_fmt(stats["entropy_bits"]), _fmt(stats["majority_share"]), _fmt(stats["effective_modes"]),
            _fmt(stats["distinct"], 1), _fmt(stats["acc_majority"], 3), _fmt(stats["acc_person"], 3)]


def rater_effect(data: Annotations, seed: int = 0) -> tuple[float, float, float]:
    """Same-index correlation between two objects of the within-object standardised number of correct places over
    all 128 receptacles, its z against the shuffled null and its p."""
    size = (data.ranks > 0).sum(0).astype(float)  # (O, J)
    spread = size.std(1, keepdims=True)
    z = np.where(spread > 0, (size - size.mean(1, keepdims=True)) / np.where(spread > 0, spread, 1), 0.0)
    corr, _, score, p = _permutation(z[..., None], generator(seed, "report", "housekeep", "rater"))
    return corr, score, p


def index_markdown(data: Annotations, rooms: Sequence[str]) -> tuple[str, list[IndexTest]]:
    rows, tests = [], []
    for room in rooms:
        t = index_test(data, room)
        tests.append(t)
        rows.append([room, t.objects, f"{t.size_corr:+.3f} (z {t.size_z:.0f}, p {t.size_p:.3f})",
                     f"{t.choice_cos:+.4f} vs {t.choice_null:+.4f} (z {t.choice_z:.1f}, p {t.choice_p:.3f})",
                     f"{t.acc_majority:.3f}", f"{t.acc_person:.3f}", f"{t.acc_shuffled:.3f}"])
    return markdown_table(["room", "objects", "same j: correct-set size corr.", "same j: first-choice cosine vs null",
                           "acc. others' majority", "+ who agrees with j elsewhere", "the same, j shuffled"], rows), tests


def index_verdict(data: Annotations, tests: Sequence[IndexTest]) -> str:
    """What the tests say, in words chosen by the numbers."""
    corr, score, p = rater_effect(data)
    gain = max(t.acc_person - t.acc_shuffled for t in tests)
    synthetic = {name: synthetic_stats(name) for name in SYNTHETIC}
    rater = (f"Over all {data.ranks.shape[0]} receptacles, how many places an annotator marks correct correlates "
             f"between two objects of the same index j by {corr:+.3f} (z {score:.0f}, p {p:.3f} against shuffled j): ")
    rater += ("index j does carry *something* of a rater (how generous an annotator is), "
              if p < 0.01 else "not even a rater effect is clear, ")
    if gain < 0.01:
        preference = (f"but not a preference: weighting the other annotators by how often they agree with j on the "
                      f"room's other objects predicts j's first choice at most {gain:+.3f} better than with j shuffled. "
                      "So the people here are independent across objects (each object's annotation drawn on its own); "
                      "a pretrained prior can learn each object's distribution of places (at best the majority choice) "
                      "but nothing that carries from one object to the next, and only a person's own corrections of "
                      "an object teach where *they* want it.")
    else:
        preference = (f"and some preference: agreement on other objects improves predicting j's first choice by up "
                      f"to {gain:+.3f} over shuffled j.")
    contrast = ("In the paper's population the same predictor gains " + ", ".join(
        f"{name} {st['acc_person'] - st['acc_majority']:+.3f}" for name, st in synthetic.items())
        + " over the majority: there a person's other placements reveal their mode, and with it this one.")
    return rater + preference + " " + contrast



def fit_markdown(data: Annotations, envs: Sequence[str], seed: int = 0) -> str:
    """The Plackett-Luce fit of a person's ordered correct places from the other train annotators' utilities
    (``housekeep.fit_rank_utility`` on seed ``seed``'s train annotations), per preset."""
    rows = []
    for env in envs:
        preset = load_preset(env)
        ranks = room_ranks(data, preset.population.room, preset.object_names, preset.location_names)
        train = make_population(preset, seed).pools["train"]
        fit = fit_rank_utility(ranks, train)
        best = float(rank_loglik(ranks, train, torch.tensor(np.log(fit.as_tuple()))))
        flat = float(rank_loglik(ranks, train, torch.full((3,), -8.0, dtype=torch.float64)))
        rows.append([env, f"{fit.gamma:.3f}", f"{fit.misplaced:.2f}", f"{fit.implausible:.2f}", f"{best:.2f}", f"{flat:.2f}"])
    return markdown_table(["env", "γ (per log-rank)", "misplaced gap", "implausible gap", "log-lik per annotation",
                           "uniform over the remaining"], rows)


Claim = Callable[..., tuple[bool | None, str]]


def claims_table(per_seed: Mapping[int, Mapping[str, Sequence[dict]]], envs: Sequence[str], switch_after: int,
                 start: Claim, tracking: Claim, switch: Claim, rows_of: Callable) -> list[list[str]]:
    """Every claim judged on each preset alone and on all of them (env order = number of receptacles), "k/S" per
    cell."""
    seeds = list(per_seed)
    episodes = max((int(r["episode"]) for s in seeds for r in per_seed[s]["adaptation"]), default=0)

    def only(rows, env):
        return [r for r in rows if r["env"] in env]

    checks = [(claim, lambda s, env, i=i: table1_claims(only(rows_of(per_seed[s]["zero_shot"]), env))[i][1:])
              for i, (claim, _, _) in enumerate(table1_claims([]))]
    checks += [
        ("BLR-HAC and the Online Transformer start above Linear (and the gap grows with the number of receptacles).",
         lambda s, env: start(only(rows_of(per_seed[s]["adaptation"]), env))),
        (f"BLR-HAC tracks the Online Transformer over {episodes} episodes at a tiny fraction of the update compute.",
         lambda s, env: tracking(only(rows_of(per_seed[s]["adaptation"]), env), only(per_seed[s]["compute"], env))),
        ("At the switch BLR-HAC drops least.",
         lambda s, env: switch(only(rows_of(per_seed[s]["switch"]), env), switch_after=switch_after)),
    ]
    table = []
    for claim, check in checks:
        cells = [claim]
        for group in [[env] for env in envs] + ([list(envs)] if len(envs) > 1 else []):
            verdict, _ = judged([check(s, group) for s in seeds], seeds)
            cells.append(verdict.replace("holds in ", "").replace(" seeds", "").replace(" seed", "")
                         .replace("not checkable (missing rows)", "—"))
        table.append(cells)
    return table


def _reference(zero_shot: Sequence[dict], env: str, name: str, split: str = "test") -> float | None:
    for r in zero_shot:
        if (r["env"], r["backbone"], r["split"], r["regime"]) == (env, name, split, "zero_shot"):
            return float(r["accuracy"])
    return None


def _adapt(adaptation: Sequence[dict], env: str, method: str, split: str = "test") -> tuple[float, float] | None:
    """Stationary accuracy at episode 1 and at the last episode."""
    curve = {int(r["episode"]): float(r["accuracy"]) for r in adaptation
             if (r["env"], r["split"], r["setting"], r["method"]) == (env, split, "stationary", method)}
    return (curve[1], curve[max(curve)]) if 1 in curve else None


def references_markdown(zero_shot: Sequence[dict], adaptation: Sequence[dict], envs: Sequence[str]) -> str:
    """The reference lines from the data beside the methods' first and last episodes (test people, stationary)."""
    rows = []
    for env in envs:
        for split in ("test", "test_far"):
            refs = [_reference(zero_shot, env, name, split) for name in ("random", "majority", "oracle")]
            best = max((r for r in zero_shot if (r["env"], r["split"], r["regime"]) == (env, split, "zero_shot")
                        and r["head"] != "-"), key=lambda r: float(r["accuracy"]), default=None)
            cells = [env, split, *("—" if v is None else f"{v:.3f}" for v in refs),
                     "—" if best is None else f"{float(best['accuracy']):.3f} ({best['backbone']}/{best['head']})"]
            for method in ("linear", "blrhac", "online_transformer", "blrhac_bayes"):
                curve = _adapt(adaptation, env, method, split)
                cells.append("—" if curve is None else f"{curve[0]:.3f} → {curve[1]:.3f}")
            rows.append(cells)
    return markdown_table(["env", "split", "random", "majority (train)", "oracle", "best Table 1 model",
                           "Linear, first → last episode", "BLR-HAC", "Online Transformer", "blrhac_bayes"], rows)


def _zs(zero_shot, env, backbone, head, split="test", regime="zero_shot") -> float | None:
    for r in zero_shot:
        if (r["env"], r["backbone"], r["head"], r["split"], r["regime"]) == (env, backbone, head, split, regime):
            return float(r["accuracy"])
    return None


def discussion_markdown(zero_shot: Sequence[dict], adaptation: Sequence[dict], envs: Sequence[str]) -> str:
    """What the numbers say, per preset, in words chosen by the numbers: the prior against the person-blind
    ceiling (the train majority), what history adds, the far people, and adaptation against the oracle."""
    lines = []
    for env in envs:
        maj, far_maj = _zs(zero_shot, env, "majority", "-"), _zs(zero_shot, env, "majority", "-", "test_far")
        oracle = _zs(zero_shot, env, "oracle", "-")
        prior, far_prior = _zs(zero_shot, env, "transformer", "prior"), _zs(zero_shot, env, "transformer", "prior", "test_far")
        later = _zs(zero_shot, env, "transformer", "prior", "test", "with_history")
        curves = {m: _adapt(adaptation, env, m) for m in ("linear", "blrhac", "online_transformer", "blrhac_bayes")}
        far = {m: _adapt(adaptation, env, m, "test_far") for m in ("linear", "blrhac")}
        if None in (maj, far_maj, oracle, prior, far_prior, later) or curves["blrhac"] is None or curves["linear"] is None:
            continue
        gap = prior - maj
        where = ("at the person-blind ceiling" if abs(gap) <= 0.03 else "below the person-blind ceiling" if gap < 0
                 else "above the person-blind ceiling (the episode's own repeats of an object tell where it goes)")
        text = (f"- **{env}**: the Transformer/prior starts at {prior:.3f}, the train majority scores {maj:.3f} "
                f"(oracle {oracle:.3f}): the prior is {where}. With the history of earlier episodes it reaches "
                f"{later:.3f} ({later - prior:+.3f}). For the far people the majority is wrong by construction "
                f"({far_maj:.3f}) and so is the prior ({far_prior:.3f}). In adaptation BLR-HAC goes "
                f"{curves['blrhac'][0]:.3f} → {curves['blrhac'][1]:.3f} and Linear {curves['linear'][0]:.3f} → "
                f"{curves['linear'][1]:.3f}")
        if far["blrhac"] and far["linear"]:
            text += (f"; far people: BLR-HAC {far['blrhac'][0]:.3f} → {far['blrhac'][1]:.3f}, Linear "
                     f"{far['linear'][0]:.3f} → {far['linear'][1]:.3f}")
        ot = curves["online_transformer"]
        if ot is not None:
            text += f"; the Online Transformer {ot[0]:.3f} → {ot[1]:.3f}"
        lines.append(text + ".")
    return "\n".join(lines)


def housekeep_envs(zero_shot: Sequence[dict]) -> list[str]:
    """The Housekeep presets among a run's envs, in the run's order."""
    return [env for env in dict.fromkeys(r["env"] for r in zero_shot) if _is_housekeep(env)]


def section_blocks(
    per_seed: Mapping[int, Mapping[str, Sequence[dict]]], zero_shot: Sequence[dict], adaptation: Sequence[dict],
    switch_after: int, start: Claim, tracking: Claim, switch: Claim, rows_of: Callable,
) -> dict[str, str]:
    """The section's tables (and the verdict on index j) by name: ``spread``, ``index``, ``index_verdict``,
    ``fit``, ``references``, ``claims`` (docs/housekeep.md holds the same blocks, from its committed evidence)."""
    envs = housekeep_envs(zero_shot)
    data = load_annotations()
    rooms = [r for r in HOUSEKEEP_ROOMS if r in {load_preset(e).population.room for e in envs}]
    index_table, tests = index_markdown(data, rooms)
    claims = markdown_table(["claim", *envs, *(["all"] if len(envs) > 1 else [])],
                            claims_table(per_seed, envs, switch_after, start, tracking, switch, rows_of))
    return {"spread": spread_markdown(data, envs), "index": index_table, "index_verdict": index_verdict(data, tests),
            "fit": fit_markdown(data, envs), "references": references_markdown(zero_shot, adaptation, envs),
            "claims": claims, "discussion": discussion_markdown(zero_shot, adaptation, envs)}


def real_preferences_markdown(
    per_seed: Mapping[int, Mapping[str, Sequence[dict]]], zero_shot: Sequence[dict], adaptation: Sequence[dict],
    switch_after: int, start: Claim, tracking: Claim, switch: Claim, rows_of: Callable,
) -> list[str]:
    """The section's lines, or none when the run has no Housekeep preset. ``zero_shot`` and ``adaptation`` are
    the rows over seeds; the claim functions are the report's own, judged per preset here."""
    if not housekeep_envs(zero_shot):
        return []
    b = section_blocks(per_seed, zero_shot, adaptation, switch_after, start, tracking, switch, rows_of)
    source = load_annotations().source
    return ["## Real preferences against the paper's population", "",
            f"People built from the Housekeep human rankings ({source['repository']}@{source['commit'][:12]}, "
            f"`{source['path']}`, sha256 `{source['sha256'][:16]}…`, MIT; docs/housekeep.md): each person takes, for "
            "each object, one annotator's ranking of the room's receptacles and puts the object at its best free "
            "place. The paper's population draws θ around 5 Gaussian modes.", "",
            "**How spread are the people?** Per object, over its people's first choices (mean over objects; the "
            "synthetic populations in groups of 10 people, as each Housekeep object has 10 annotators; the last two "
            "columns predict a person's first choice from the others', leave-one-out):", "", b["spread"], "",
            f"**Is annotation index j one person across objects?** Permutation tests ({PERMUTATIONS} shuffles of j "
            "within every object), per room, and what knowing j's choices on the room's other objects adds to "
            "predicting j's first choice (leave-one-out):", "", b["index"], "", b["index_verdict"], "",
            "**How well do the others predict a person's order?** The Plackett–Luce model of each train annotation's "
            "ordered correct places, under the mean utility the object's *other* train annotations give every "
            "receptacle (the k-th correct place −γ·log k, misplaced and implausible ones below by the gaps; fitted by "
            "maximum likelihood on seed 0's train annotations). A person's own temperature is not fitted there: under "
            "a person's own utilities every factor of their ranking's likelihood grows as the temperature falls, so "
            "its maximum is at 0, the argmax person the presets use.", "", b["fit"], "",
            "**Reference lines and the methods** (first episode; adaptation stationary, first → last episode; "
            "mean over seeds):", "", b["references"], "",
            "**The paper's claims on the Housekeep presets** (seeds in which each holds; the last column judges "
            "all presets together, ordered by their number of receptacles):", "", b["claims"], "",
            "**What changes against the paper's population, and why** (test people unless said):", "",
            b["discussion"], ""]
