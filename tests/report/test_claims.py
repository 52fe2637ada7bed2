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


def compute_rows(env="small", ot_flops=1e9, ot_latency=100000, blrhac_latency=10):
    """compute.csv rows: BLR-HAC's dense update 2·O·L = 50 FLOPs (the paper's too), the Online Transformer's
    ``ot_flops`` (the paper's 400 M: a ratio of 8e6)."""
    return [
        {"env": env, "method": "blrhac", "latency_update_us": blrhac_latency, "flops_update": 0, "flops_update_dense": 50,
         "paper_flops_update": 50},
        {"env": env, "method": "online_transformer", "latency_update_us": ot_latency, "flops_update": ot_flops,
         "flops_update_dense": "nan", "paper_flops_update": 4e8},
    ]


START = {("small", "linear"): [0.4, 0.8], ("small", "blrhac"): [0.6, 0.85], ("small", "online_transformer"): [0.62, 0.86]}


def test_the_start_claim_is_not_checkable_with_one_env_whatever_its_first_part_says():
    """"... start above Linear, and the gap grows with env size": one env cannot show growth (as Table 1's growing
    gap is None with one env), so the whole claim is not checkable; the evidence still says how they started."""
    ok, text = start_claim(ad_rows(START))
    assert ok is None and "they start above Linear: yes" in text and "needs several envs" in text
    below = {**START, ("small", "blrhac"): [0.3, 0.6]}
    ok, text = start_claim(ad_rows(below))
    assert ok is None and "they start above Linear: no" in text


def test_the_start_claim_over_envs_needs_both_parts():
    medium = {("medium", m): [a - 0.2 if m == "linear" else a, b] for (_, m), (a, b) in START.items()}
    assert start_claim(ad_rows({**START, **medium}))[0] is True  # gaps +0.2, then +0.4: grows
    shrinking = {("medium", m): [a + 0.05 if m == "linear" else a, b] for (_, m), (a, b) in START.items()}
    ok, text = start_claim(ad_rows({**START, **shrinking}))
    assert ok is False and "does not grow monotonically" in text
    below = {**START, ("small", "online_transformer"): [0.3, 0.86]}
    assert start_claim(ad_rows({**below, **medium}))[0] is False  # grows, but one starts below Linear
    assert start_claim(ad_rows({("small", "linear"): [0.4]}))[0] is None


def test_the_tracking_claim_reads_the_update_flops_against_the_papers_ratio_not_the_latency():
    rows = ad_rows(START)
    ok, text = tracking_claim(rows, compute_rows())
    assert ok is True and "update FLOPs ratio 2.0e+07 (the paper's 8.0e+06)" in text and "0.1 × the paper's" in text
    # a latency ratio of 10,000x with only 100x the FLOPs (a ratio 8e4 short of the paper's 8e6 / 10): no tiny fraction
    ok, text = tracking_claim(rows, compute_rows(ot_flops=5000))
    assert ok is False and "update latency ratio 10,000×" in text
    assert tracking_claim(rows, compute_rows(ot_flops=8e6 * 50 * 0.1))[0] is True  # the threshold itself holds
    far = ad_rows({**START, ("small", "blrhac"): [0.3, 0.6]})
    assert tracking_claim(far, compute_rows())[0] is False  # far from the Online Transformer
    older = [{k: v for k, v in r.items() if k != "paper_flops_update"} for r in compute_rows()]
    assert tracking_claim(rows, older)[0] is None
    assert tracking_claim(rows, compute_rows()[:1])[0] is None


def switch_rows(drops, split="test"):
    return [{"env": "small", "split": split, "method": m, "drop": d} for m, d in drops.items()]


def test_the_switch_claim_needs_the_papers_three_methods():
    assert switch_claim(switch_rows({"blrhac": 0.1, "linear": 0.3, "online_transformer": 0.2}))[0] is True
    assert switch_claim(switch_rows({"blrhac": 0.25, "linear": 0.3, "online_transformer": 0.2}))[0] is False
    ok, text = switch_claim(switch_rows({"blrhac": 0.1, "linear": 0.3}))  # the Online Transformer absent
    assert ok is None and "needs nonstationary rows of linear, blrhac, online_transformer" in text
    with_ablation = switch_rows({"blrhac": 0.1, "linear": 0.3, "online_transformer": 0.2, "blrhac_once": 0.0})
    assert switch_claim(with_ablation)[0] is True  # an ablation is not one of the paper's methods
    assert switch_claim([])[0] is None


def test_the_switch_claim_by_the_authors_score_reads_drop_authors():
    summary = [{"env": "small", "split": "test", "method": m, "drop": d, "drop_authors": t}
               for m, d, t in [("blrhac", 0.1, 0.5), ("linear", 0.3, 0.4), ("online_transformer", 0.2, 0.2)]]
    assert switch_claim(summary)[0] is True
    ok, text = switch_claim(summary, column="drop_authors")
    assert ok is False and "blrhac +0.500" in text
    older = [{k: v for k, v in r.items() if k != "drop_authors"} for r in summary]  # a CSV from before the column
    assert switch_claim(older, column="drop_authors") == (None, "needs drop_authors (adaptation_switch.csv made before it existed)")
