"""The main job's headline (report.headline): Table 1's two prior cells under ours, the authors' protocol and their
padding alone, and a reading whose every number and conclusion comes from those cells."""

import pytest

from blrhac_rl.report.fidelity import fidelity_markdown, partial_protocols, whole_protocols
from blrhac_rl.report.headline import HEADLINE_PROTOCOLS, headline_cells, headline_markdown, headline_reading
from blrhac_rl.report.report import differences_markdown, linear_sweep_line, prior_heads_lines
from blrhac_rl.report.table1 import zero_shot_markdown

PAPER = {"transformer": 0.771, "shallow_linear": 0.665}  # small, prior (paper Table 1)


def row(protocol, backbone, accuracy, head="prior", env="small", split="test", regime="zero_shot", half=0.03):
    return {"protocol": protocol, "env": env, "backbone": backbone, "head": head, "split": split, "regime": regime,
            "accuracy": accuracy, "ci_low": accuracy - half, "ci_high": accuracy + half, "accuracy_choice": accuracy,
            "choice_ci_low": accuracy - half, "choice_ci_high": accuracy + half}


def headline_rows(scores):
    """scores: {protocol: (transformer, shallow_linear)} -> the two prior cells' rows under each protocol."""
    return [row(p, b, a) for p, pair in scores.items() for b, a in zip(("transformer", "shallow_linear"), pair)]


#: as the main job measured it: their padding lifts both cells, their rack and theta loss take some back
MEASURED = {"ours": (0.657, 0.625), "authors": (0.750, 0.652), "authors_history_padding": (0.787, 0.762)}


def test_the_cells_are_those_every_headline_protocol_scored_and_the_paper_reports():
    rows = headline_rows(MEASURED) + [row("ours", "mlp", 0.7), row("authors", "transformer", 0.1, head="no_prior"),
                                      row("ours", "transformer", 0.4, split="test_far"), row("ours", "transformer", 0.5, env="tiny"),
                                      row("authors", "transformer", 0.5, env="tiny")]
    cells = headline_cells(rows)
    assert [(c["env"], c["backbone"], c["paper"]) for c in cells] == [("small", "transformer", 0.771), ("small", "shallow_linear", 0.665)]
    assert cells[0]["authors"] == pytest.approx((0.750, 0.720, 0.780))
    without_padding = [r for r in rows if r["protocol"] != "authors_history_padding"]
    assert headline_cells(without_padding) == [] and headline_markdown(without_padding) == []
    assert HEADLINE_PROTOCOLS == ("ours", "authors", "authors_history_padding")


def test_the_reading_says_what_the_padding_is_worth_and_that_it_is_most_of_the_gap():
    (line,) = headline_reading(headline_cells(headline_rows(MEASURED)))
    # padding alone: +0.130 and +0.137 (mean +0.13); the rest -0.037 and -0.110 (mean -0.07); the whole +0.06
    assert "their history padding shows the model each episode's first answer; worth +0.13 in small" in line.lower()
    assert "Transformer/prior +0.130, ShallowLinear/prior +0.137" in line
    assert "Their rack and θ loss on top: -0.07; their whole protocol: +0.06." in line
    # the paper within the authors' CI: 0.771 in [0.720, 0.780], 0.665 in [0.622, 0.682]; within ours in neither
    assert "within the 95% CI of the authors' protocol in 2 of 2 cells, of ours in 0" in line
    assert "0.017 from the paper on average under theirs, 0.077 under ours" in line
    assert line.endswith("So here the gap to the paper is the protocol, and most of it the history padding.")


def test_the_reading_says_so_when_the_padding_is_not_most_of_it():
    scores = {"ours": (0.657, 0.625), "authors": (0.760, 0.660), "authors_history_padding": (0.667, 0.630)}
    (line,) = headline_reading(headline_cells(headline_rows(scores)))
    assert "worth +0.01 in small" in line and "Their rack and θ loss on top: +0.06" in line
    assert line.endswith("So here the gap to the paper is the protocol, but not mostly its history padding.")


def test_the_reading_says_how_much_of_the_gap_their_protocol_closes_when_it_does_not_reach_the_paper():
    scores = {"ours": (0.480, 0.485), "authors": (0.510, 0.557), "authors_history_padding": (0.535, 0.588)}
    (line,) = headline_reading(headline_cells(headline_rows(scores)))
    assert "in 0 of 2 cells, of ours in 0" in line
    assert line.endswith("So here their protocol closes 0.051 of the 0.236 average gap, most of it by the history "
                         "padding; the rest this run does not explain.")


def test_the_reading_says_so_when_ours_already_agrees_with_the_paper():
    scores = {"ours": (0.760, 0.660), "authors": (0.770, 0.670), "authors_history_padding": (0.790, 0.690)}
    (line,) = headline_reading(headline_cells(headline_rows(scores)))
    assert line.endswith("So here ours already agrees with the paper (within its CI in every cell).")


def test_the_reading_says_so_when_their_protocol_is_no_closer_to_the_paper():
    scores = {"ours": (0.740, 0.640), "authors": (0.850, 0.560), "authors_history_padding": (0.890, 0.790)}
    (line,) = headline_reading(headline_cells(headline_rows(scores)))
    assert "in 0 of 2 cells, of ours in 1" in line
    assert line.endswith("So here the authors' protocol does not bring these cells closer to the paper than ours.")


def test_the_reading_is_one_line_per_env():
    medium = [{**r, "env": "medium", "accuracy_choice": r["accuracy_choice"] - 0.1} for r in headline_rows(MEASURED)]
    lines = headline_reading(headline_cells(headline_rows(MEASURED) + medium))
    assert len(lines) == 2 and "in small**" in lines[0] and "in medium**" in lines[1]


def test_the_section_tables_every_protocol_beside_the_paper_and_points_to_the_docs():
    text = "\n".join(headline_markdown(headline_rows(MEASURED), "95% CI over seeds"))
    assert text.startswith("## Headline: why our Table 1 differs from the paper's")
    assert "[95% CI over seeds]" in text
    assert "| small | Transformer/prior | 0.771 | 0.657 [0.627, 0.687] | 0.750 [0.720, 0.780] | 0.787 [0.757, 0.817] | +0.130 |" in text
    assert "`docs/reproduction.md`" in text and "`docs/evidence/`" in text


def test_headline_only_protocols_are_no_table_1_of_their_own():
    """With ours for every model and the headline's two cells under the authors' protocol, the whole-protocol
    attribution table and the claims under the authors' protocol stay out (they would judge two cells)."""
    ours = [row("ours", b, 0.6, head=h) for b in ("shallow_linear", "transformer") for h in ("prior", "no_prior")]
    headline = [r for r in headline_rows(MEASURED) if r["protocol"] != "ours"]
    rows = ours + headline
    assert partial_protocols(rows) == ["authors", "authors_history_padding"]
    assert whole_protocols(rows) == ours and fidelity_markdown(rows) == ""
    text = zero_shot_markdown(rows)
    assert "## Headline" in text and "claims under the authors' protocol" not in text
    whole = ours + [{**r, "protocol": "authors"} for r in ours]  # a whole authors' Table 1 (protocol=authors or both)
    assert partial_protocols(whole) == [] and "claims under the authors' protocol" in zero_shot_markdown(whole)


def test_why_the_prior_heads_differ_comes_from_the_headline_or_points_to_the_docs():
    cells = headline_cells(headline_rows(MEASURED))
    measured = prior_heads_lines(-0.077, cells)
    assert "This run measured why" in measured[0] and "closer to the paper in 2 of its 2 cells" in measured[0]
    assert "their history padding alone moves them by +0.134 on average, their rack and θ loss on top by -0.074" in measured[0]
    assert "`docs/reproduction.md`" in measured[1] and "scale curve" in measured[1]
    pointer = prior_heads_lines(-0.077, [])
    assert "did not measure why (`headline=false`)" in pointer[0] and "`docs/reproduction.md`" in pointer[0]
    assert prior_heads_lines(0.01, cells) == []  # not below the paper: nothing to explain
    assert not any("first suspect" in line or "quick scale trains on" in line for line in measured + pointer)


def alpha_rows(same, env="small"):
    return [{"env": env, "lr": lr, "accuracy": 0.85, "same_decisions_as_first": str(s)} for lr, s in zip((1, 5, 10), same)]


def test_the_linear_sweep_line_follows_its_own_flag():
    assert linear_sweep_line(alpha_rows([True, True, True])).startswith("- **The Linear learning-rate sweep changes nothing.**")
    changed = linear_sweep_line(alpha_rows([True, True, True]) + alpha_rows([True, False, True], env="medium"))
    assert changed.startswith("- **The Linear learning-rate sweep changes Linear's decisions here**")
    assert "medium (α=1: 0.850, α=5: 0.850, α=10: 0.850; identical decisions: no)" in changed
    assert "changes nothing" not in changed


def test_the_no_prior_cells_point_to_where_the_authors_protocol_was_run_unless_this_run_ran_it():
    ours = [row("ours", b, a, head="no_prior") for b, a in (("shallow_linear", 0.63), ("transformer", 0.64))]
    ours += [{**row("ours", "population_mean", 0.53, head="-")}]
    pointer = "Not run here: the no-prior heads under the authors' protocol"
    assert any(pointer in line for line in differences_markdown(ours, [], [], (), ours))
    theirs = [{**r, "protocol": "authors"} for r in ours]
    assert not any(pointer in line for line in differences_markdown(ours, [], [], (), ours + theirs))


def test_the_no_prior_cells_are_set_beside_the_population_mean_policy():
    """Small's paper no-prior cells average (0.413 + 0.729) / 2 = 0.571: below, at or above a fixed policy."""
    def rows(mean_policy):
        ours = [row("ours", b, a, head="no_prior") for b, a in (("shallow_linear", 0.63), ("transformer", 0.64))]
        return ours + [row("ours", "population_mean", mean_policy, head="-")]
    def line(mean_policy):
        return next(l for l in differences_markdown(rows(mean_policy), [], []) if l.startswith("  - small: our no-prior"))
    assert "fall below even that fixed policy" in line(0.65)
    assert "sit at what that fixed policy scores in our populations, ours +0.075 above it" in line(0.56)
    assert "sit above the population-mean policy too" in line(0.45)
