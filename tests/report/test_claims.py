"""The claim checks of the reports decide from the tables: each verdict flips when the numbers do."""

from blrhac_rl.report.report import start_claim, switch_claim, tracking_claim
from blrhac_rl.report.table1 import paper_markdown, table1_claims, table1_markdown


def zs_rows(scores):
    """scores: {(env, backbone, head): accuracy} -> zero_shot.csv-like rows."""
    return [
        {"env": e, "backbone": b, "head": h, "split": "test", "regime": "zero_shot", "accuracy": a,
         "ci_low": a - 0.01, "ci_high": a + 0.01}
        for (e, b, h), a in scores.items()
    ]


def paper_like(env, base, gap):
    out = {}
    for i, b in enumerate(["shallow_linear", "deep_linear", "mlp", "transformer"]):
        out[(env, b, "no_prior")] = base + 0.05 * i
        out[(env, b, "prior")] = base + 0.05 * i + gap
    return out


def test_table1_claims_hold_and_fail_with_the_numbers():
    rows = zs_rows({**paper_like("small", 0.5, 0.02), **paper_like("medium", 0.4, 0.05)})
    verdicts = [ok for _, ok, _ in table1_claims(rows)]
    assert verdicts == [True, True, True, True]
    worse = zs_rows({**paper_like("small", 0.5, 0.05), **paper_like("medium", 0.4, 0.02)})
    assert [ok for _, ok, _ in table1_claims(worse)][2] is False
    broken = paper_like("small", 0.5, 0.02)
    broken[("small", "shallow_linear", "prior")] = 0.99
    assert [ok for _, ok, _ in table1_claims(zs_rows(broken))] == [False, True, None, False]
    table = table1_markdown(rows)
    assert "| model | small no-prior | small prior | medium no-prior | medium prior |" in table


def test_beside_the_paper_leaves_out_a_backbone_neither_run_nor_in_the_paper():
    rows = [{**r, "accuracy_choice": r["accuracy"]} for r in zs_rows({("small", "transformer", "prior"): 0.7,
                                                                     ("small", "transformer", "no_prior"): 0.6})]
    table = paper_markdown(rows)
    assert "| transformer | 0.600 / 0.700 | 0.729 / 0.771 |" in table
    assert "| mlp | — / — | 0.605 / 0.759 |" in table  # not run here, but the paper has it
    assert "authors_linear" not in table  # neither run nor in the paper
    with_it = rows + [{**rows[0], "backbone": "authors_linear"}]
    assert "| authors_linear |" in paper_markdown(with_it)


def ad_rows(values):
    return [
        {"env": e, "split": "test", "setting": "stationary", "method": m, "episode": ep, "accuracy": a}
        for (e, m), accs in values.items() for ep, a in enumerate(accs, 1)
    ]


def test_adaptation_claims():
    rows = ad_rows({("small", "linear"): [0.4, 0.8], ("small", "blrhac"): [0.6, 0.85], ("small", "online_transformer"): [0.62, 0.86]})
    compute = [
        {"env": "small", "method": "blrhac", "latency_update_us": 10, "flops_update_dense": 50},
        {"env": "small", "method": "online_transformer", "latency_update_us": 100000, "flops_update": 1e8},
    ]
    assert start_claim(rows)[0] is True
    assert tracking_claim(rows, compute)[0] is True
    far = ad_rows({("small", "linear"): [0.4, 0.8], ("small", "blrhac"): [0.3, 0.6], ("small", "online_transformer"): [0.62, 0.86]})
    assert start_claim(far)[0] is False and tracking_claim(far, compute)[0] is False
    summary = [{"env": "small", "split": "test", "method": m, "drop": d} for m, d in [("blrhac", 0.1), ("linear", 0.3)]]
    assert switch_claim(summary)[0] is True
    summary[0]["drop"] = 0.5
    assert switch_claim(summary)[0] is False
    assert switch_claim([])[0] is None


def test_the_switch_claim_by_the_authors_score_reads_drop_authors():
    summary = [{"env": "small", "split": "test", "method": m, "drop": d, "drop_authors": t}
               for m, d, t in [("blrhac", 0.1, 0.5), ("linear", 0.3, 0.4)]]
    assert switch_claim(summary)[0] is True
    ok, text = switch_claim(summary, column="drop_authors")
    assert ok is False and "blrhac +0.500" in text
    older = [{k: v for k, v in r.items() if k != "drop_authors"} for r in summary]  # a CSV from before the column
    assert switch_claim(older, column="drop_authors") == (None, "needs drop_authors (adaptation_switch.csv made before it existed)")
