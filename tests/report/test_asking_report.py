"""The report's "Beyond the paper" section from asking_summary.csv rows: the posterior against BLR-HAC with and
without asking, judged against the 30% target, and nothing when no run asked."""

from blrhac_rl.report.asking import asking_against, asking_markdown, fewer_interventions


def row(method, eps, interventions, error, split="test"):
    return {"env": "small", "split": split, "setting": "stationary", "method": method, "ask_epsilon": eps, "tau": 0.5,
            "error_rate": error, "placed_share": 0.9, "questions": 1.0, "corrections": interventions - 1.0,
            "interventions": interventions, "interventions_ci_low": interventions - 1, "interventions_ci_high": interventions + 1,
            "interventions_no_asking": 5.0, "final_accuracy": 0.95}


def test_the_section_compares_the_posterior_with_blrhac_and_judges_the_target():
    summary = [row("blrhac", "", 10.0, 0.1), row("blrhac_bayes", "", 6.0, 0.06), row("blrhac", 0.1, 20.0, 0.09),
               row("blrhac_bayes", 0.1, 8.0, 0.1), row("blrhac", "", 10.0, 0.1, "test_far"),
               row("blrhac_bayes", "", 8.0, 0.08, "test_far")]
    reductions = fewer_interventions(summary)
    assert [r[:4] for r in reductions] == [("small", "test", 6.0, 10.0), ("small", "test_far", 8.0, 10.0)]
    assert [round(r[4], 9) for r in reductions] == [0.4, 0.2]
    assert asking_against(summary) == [("small", "test", 0.1, 8.0, 0.1, 20.0, 0.09)]
    text = "\n".join(asking_markdown(summary, [{"env": "small", "bayes_precision": 0.3, "chosen": "True"}]))
    assert "Prior precision chosen on the **eval** split (`precision_sweep.csv`): small 0.3." in text
    assert "| small | test | 6.00 | 10.00 | 40% | yes |" in text and "| small | test_far | 8.00 | 10.00 | 20% | **no** |" in text
    assert "| small | test | 0.10 | 8.0 | 0.100 | 20.0 | 0.090 | 60% |" in text
    assert "asking cannot lower the interventions" in text
    assert asking_markdown([], []) == []


def test_the_error_target_is_judged_from_the_rows_not_asserted():
    summary = [row("blrhac", "", 10.0, 0.2), row("blrhac", 0.1, 20.0, 0.09), row("blrhac_bayes", 0.1, 8.0, 0.1),
               row("blrhac_bayes", 0.05, 8.0, 0.07)]
    text = "\n".join(asking_markdown(summary, []))
    assert "its error rate then stays below ε" not in text
    assert ("The error rate of the placements made is at most ε in 2 of the 3 asking runs here (stationary); above it "
            "in small test blrhac_bayes at ε = 0.05 (0.070).") in text
    within = "\n".join(asking_markdown(summary[:3], []))
    assert "at most ε in 2 of the 2 asking runs here (stationary)." in within
