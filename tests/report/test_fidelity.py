"""The switch drops under every protocol, one column each (issue 16, item 3)."""

from blrhac_rl.report.fidelity import authors_switch_markdown, switch_attribution_markdown


def row(protocol, method, drop, switch, split="test"):
    return {"protocol": protocol, "env": "small", "split": split, "method": method, "drop": drop, "switch": switch}


def test_switch_drops_one_column_per_protocol_and_how_people_switched():
    rows = [
        row("ours", "blrhac", 0.406, "random"), row("ours", "online_transformer", 0.430, "random"),
        row("ours", "blrhac_once", 0.5, "random"), row("ours", "blrhac", 0.9, "random", split="test_far"),
        row("authors", "blrhac", 0.352, "blocks of 4"), row("authors", "online_transformer", 0.192, "blocks of 2"),
        row("authors_switch_schedule", "blrhac", 0.371, "blocks of 4"),
        row("authors_switch_schedule", "online_transformer", 0.192, "blocks of 2"),
    ]
    table = switch_attribution_markdown(rows).splitlines()
    assert "| env | method | ours | authors | authors_switch_schedule | switch (ours / authors) |" in table
    assert "| small | blrhac | +0.406 | +0.352 | +0.371 | random / blocks of 4 |" in table
    assert "| small | online_transformer | +0.430 | +0.192 | +0.192 | random / blocks of 2 |" in table
    assert not any("blrhac_once" in line or "0.900" in line for line in table)  # an ablation (ours only); another split
    assert switch_attribution_markdown([r for r in rows if r["protocol"] == "ours"]) == ""


def test_the_evidence_line_gives_the_online_transformers_drop_under_ours():
    evidence = [{"env": "small", "method": m, "protocol": "ours", "drop": 0.4} for m in ("blrhac", "linear")]
    switch = [row("ours", "online_transformer", 0.430, "random"), row("authors", "online_transformer", 0.192, "blocks of 2")]
    (line,) = authors_switch_markdown(evidence, switch)
    assert line.endswith("Online Transformer (ours): 0.430.")
