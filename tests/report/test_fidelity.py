"""The switch drops and the stationary curves under every protocol, one column each (issue 16, item 3)."""

from blrhac_rl.report.fidelity import (
    authors_switch_markdown, first_label_markdown, stationary_attribution_markdown, switch_attribution_markdown,
)


def row(protocol, method, drop, switch, split="test", drop_authors=None):
    return {"protocol": protocol, "env": "small", "split": split, "method": method, "drop": drop, "switch": switch,
            "drop_authors": drop if drop_authors is None else drop_authors}


def test_switch_drops_one_column_per_protocol_and_how_people_switched():
    rows = [
        row("ours", "blrhac", 0.406, "random"), row("ours", "online_transformer", 0.430, "random"),
        row("ours", "blrhac_once", 0.5, "random"), row("ours", "blrhac", 0.9, "random", split="test_far"),
        row("authors", "blrhac", 0.352, "blocks of 4", drop_authors=0.48),
        row("authors", "online_transformer", 0.192, "blocks of 2"),
        row("authors_switch_schedule", "blrhac", 0.371, "blocks of 4"),
        row("authors_switch_schedule", "online_transformer", 0.192, "blocks of 2"),
    ]
    table = switch_attribution_markdown(rows).splitlines()
    assert "| env | method | ours | authors | authors_switch_schedule | authors, their score | switch (ours / authors) |" in table
    assert "| small | blrhac | +0.406 | +0.352 | +0.371 | +0.480 | random / blocks of 4 |" in table
    assert "| small | online_transformer | +0.430 | +0.192 | +0.192 | +0.192 | random / blocks of 2 |" in table
    assert not any("blrhac_once" in line or "0.900" in line for line in table)  # an ablation (ours only); another split
    assert switch_attribution_markdown([r for r in rows if r["protocol"] == "ours"]) == ""


def test_stationary_curves_one_column_per_protocol_first_episode_and_mean():
    def point(protocol, method, episode, accuracy, setting="stationary", split="test"):
        return {"protocol": protocol, "env": "small", "split": split, "setting": setting, "method": method,
                "episode": episode, "accuracy": accuracy}
    rows = [point("ours", "blrhac", 0, 0.1), point("ours", "blrhac", 1, 0.7), point("ours", "blrhac", 2, 0.9),
            point("authors", "blrhac", 1, 0.6), point("authors", "blrhac", 2, 0.7),
            point("ours", "blrhac_once", 1, 0.5), point("ours", "blrhac", 1, 0.2, setting="nonstationary"),
            point("ours", "blrhac", 1, 0.3, split="test_far")]
    table = stationary_attribution_markdown(rows).splitlines()
    assert "| env | method | ours | authors |" in table
    assert "| small | blrhac | 0.700 / 0.800 | 0.600 / 0.650 |" in table  # the warm-up (episode 0) left out
    assert not any("blrhac_once" in line for line in table)  # an ablation: ours only
    assert stationary_attribution_markdown([r for r in rows if r["protocol"] == "ours"]) == ""


def test_the_evidence_line_gives_the_online_transformers_drop_under_ours():
    evidence = [{"env": "small", "method": m, "protocol": "ours", "drop": 0.4} for m in ("blrhac", "linear")]
    switch = [row("ours", "online_transformer", 0.430, "random"), row("authors", "online_transformer", 0.192, "blocks of 2")]
    (line,) = authors_switch_markdown(evidence, switch)
    assert line.endswith("Online Transformer (ours): 0.430.")


def test_the_first_label_table_reads_each_protocol_and_counts_every_wrong_first_decision_right_as_a_ceiling():
    def ot(protocol, setting, episode, accuracy, first):
        return {"protocol": protocol, "env": "small", "split": "test", "setting": setting, "method": "online_transformer",
                "episode": episode, "accuracy": accuracy, "accuracy_first": first}
    rows = [ot("authors", "stationary", 0, 0.1, 0.0), ot("authors", "stationary", 1, 0.8, 0.5),
            ot("authors", "stationary", 2, 0.9, 1.0), ot("authors", "nonstationary", 1, 0.9, 1.0),
            ot("authors", "nonstationary", 2, 0.5, 0.0), ot("authors_history_padding", "stationary", 1, 0.6, 1.0),
            ot("authors_rack", "stationary", 1, 0.6, 1.0)]
    assert first_label_markdown(rows, {}, switch_after=1) == ""  # N unknown for the env: left out
    table = first_label_markdown(rows, {"small": 5}, switch_after=1).splitlines()
    header = ("| protocol | env | setting | mean | first decisions right | mean, every first right | drop | "
              "drop, every first right |")
    assert header in table
    # small: N = 5; the warm-up (episode 0) is left out; the padding alone before the authors', the rack not read
    rows_of_table = [line for line in table if line.startswith("| authors")]
    assert rows_of_table == [
        "| authors_history_padding | small | stationary | 0.600 | 1.000 | 0.600 | — | — |",
        "| authors | small | stationary | 0.850 | 0.750 | 0.900 | — | — |",
        "| authors | small | nonstationary | 0.700 | 0.500 | 0.800 | +0.400 | +0.200 |",
    ]
    assert first_label_markdown([{**r, "accuracy_first": ""} for r in rows], {"small": 5}) == ""
