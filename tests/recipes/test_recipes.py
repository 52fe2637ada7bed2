"""Smoke tests of the zero_shot and adapt entry points with tiny overrides (reproduce has its own)."""

import json
import os
from pathlib import Path

import pytest

from blrhac_rl.report.tables import read_csv
from recipe_process import run_recipe

ROOT = Path(__file__).resolve().parents[2]
TINY_TRAIN = [
    "train.max_steps=10", "train.eval_interval=10", "train.eval_windows=64", "logger.backends=[csv]", "progress=false", "workers=1",
]
#: A narrower psi with a shorter history than the quick preset's, for the runs whose checks do not depend on its size.
TINY_MODEL = ["model.d_model=16", "model.history=8"]


def run(recipe, *args, cwd):
    return run_recipe(recipe, *args, cwd=cwd, env={**os.environ, "WANDB_MODE": "offline"})


@pytest.mark.cost(7)
def test_zero_shot_recipe(tmp_path):
    """Table 1's pretrainings in 2 spawned worker processes give the table they give in the recipe's process."""
    out, here = tmp_path / "zs", tmp_path / "zs-one-worker"
    args = ["env=kitchen", "backbones=[mlp]", "heads=[prior,no_prior]", *TINY_MODEL, *[a for a in TINY_TRAIN if a != "workers=1"]]
    proc = run("zero_shot.py", *args, "workers=2", f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = run("zero_shot.py", *args, "workers=1", f"out_dir={here}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "zero_shot.csv").read_bytes() == (here / "zero_shot.csv").read_bytes()
    rows = read_csv(out / "zero_shot.csv")
    assert {(r["backbone"], r["head"]) for r in rows} == {("mlp", "prior"), ("mlp", "no_prior"), ("random", "-"), ("population_mean", "-")}
    assert "| model | kitchen no-prior | kitchen prior |" in (out / "zero_shot.md").read_text()
    assert (out / "kitchen" / "models" / "mlp-prior" / "best.pt").is_file()


def test_zero_shot_recipe_under_both_protocols_attributes_each_option(tmp_path):
    """protocol=both: ours, the authors', and each of their options alone, in one zero_shot.csv; each option
    trains models of its own (the unmasked one only for the no-prior head), shared by the protocols that need
    the same model."""
    out = tmp_path / "zs"
    proc = run("zero_shot.py", "env=small", "backbones=[shallow_linear]", "protocol=both", *TINY_MODEL, *TINY_TRAIN,
               f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_csv(out / "zero_shot.csv")
    by = {(r["protocol"], r["head"], r["split"], r["regime"]): r for r in rows if r["backbone"] == "shallow_linear"}
    assert {r["protocol"] for r in rows} == {
        "ours", "authors", "authors_history_padding", "authors_rack", "authors_bc_mask", "authors_theta_loss"}
    def same(a, b, head, split, regime):
        return all(by[(a, head, split, regime)][c] == by[(b, head, split, regime)][c] for c in ("accuracy", "regret"))

    views = {(k[2], k[3]) for k in by}
    for view in views:  # a theta head is masked under every protocol
        assert same("authors_bc_mask", "ours", "prior", *view)
    assert not all(same("ours", "authors_bc_mask", "no_prior", *view) for view in views), "the unmasked head changed nothing"
    for view in views:  # their theta loss (fact 14) trains the theta head only
        assert same("authors_theta_loss", "ours", "no_prior", *view)
    assert not all(same("ours", "authors_theta_loss", "prior", *view) for view in views), "their theta loss changed nothing"
    for option in ("authors_history_padding", "authors_rack"):  # what both heads are shown
        assert not all(same("ours", option, head, *view) for view in views for head in ("prior", "no_prior")), option
    assert sorted(p.name for p in (out / "small" / "models").iterdir()) == [
        "shallow_linear-no_prior", "shallow_linear-no_prior-first_sequence_rack",
        "shallow_linear-no_prior-first_step", "shallow_linear-no_prior-first_step-first_sequence_rack-unmasked",
        "shallow_linear-no_prior-unmasked", "shallow_linear-prior", "shallow_linear-prior-authors_future",
        "shallow_linear-prior-first_sequence_rack", "shallow_linear-prior-first_step",
        "shallow_linear-prior-first_step-first_sequence_rack-authors_future",
    ]
    assert "## Under the authors' protocol and each of its options" in (out / "zero_shot.md").read_text()
    bad = run("zero_shot.py", "env=small", "protocol=theirs", f"out_dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.startswith("error: protocol:") and not (tmp_path / "bad").exists()
    bad = run("zero_shot.py", "env=small", "model.history_padding=first_step", f"out_dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert bad.returncode == 2 and "use protocol=authors" in bad.stderr and not (tmp_path / "bad").exists()


def test_the_authors_linear_model_is_a_table1_row_of_its_own_under_their_bc_mask(tmp_path):
    """model=authors_linear (their linear net on one-hot tokens) with their linear BC head, unmasked as their
    code trains and scores it: a Table 1 row like any other, and the paper's four backbones are not trained."""
    out = tmp_path / "zs"
    proc = run("zero_shot.py", "env=small", "model=authors_linear", "model.d_model=16", "model.num_layers=2",
               "backbones=[authors_linear]", "heads=[no_prior_linear]", "protocol=authors_bc_mask", *TINY_TRAIN,
               f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [r for r in read_csv(out / "zero_shot.csv") if r["backbone"] == "authors_linear"]
    assert {(r["protocol"], r["head"]) for r in rows} == {("authors_bc_mask", "no_prior_linear")}
    assert [p.name for p in (out / "small" / "models").iterdir()] == ["authors_linear-no_prior_linear-unmasked"]
    config = json.loads((out / "small" / "models" / "authors_linear-no_prior_linear-unmasked" / "config.json").read_text())
    assert config["model"]["dropout"] == 0.25 and config["model"]["head_dropout"] == 0.0
    assert config["model"]["mask_occupied"] is False


def test_adapt_recipe(tmp_path):
    out = tmp_path / "adapt"
    proc = run(
        "adapt.py", "env=small", "setting=nonstationary", "adapt.methods=[linear,blrhac_once]", "adapt.num_people=8",
        "adapt.episodes=3", "adapt.switch_episode=1", "adapt.update=logistic", *TINY_MODEL, *TINY_TRAIN, f"out_dir={out}", cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_csv(out / "adaptation.csv")
    assert {r["method"] for r in rows} == {"linear", "blrhac_once"} and {r["setting"] for r in rows} == {"nonstationary"}
    assert (out / "adaptation_nonstationary.png").is_file() and not (out / "adaptation_stationary.png").exists()
    assert {r["method"] for r in read_csv(out / "compute.csv")} == {"linear", "blrhac_once"}
    assert "drop at switch" in proc.stdout


@pytest.mark.cost(5)
def test_adapt_recipe_fits_the_prior_precision_on_eval_and_scores_asking(tmp_path):
    """The posterior methods' prior precision is chosen on the eval split; with ask_epsilon every method is
    calibrated on eval and scored on the test splits: questions and corrections add up, asking never lowers the
    interventions (a question replaces a placement that was right or wrong), and never asking is the baseline."""
    out = tmp_path / "adapt"
    proc = run(
        "adapt.py", "env=small", "setting=stationary", "adapt.methods=[linear,blrhac_bayes,blrhac_alpaca]", "adapt.num_people=8",
        "adapt.sweep_people=8", "adapt.episodes=3", "adapt.switch_episode=1", "adapt.ask_epsilon=[0.1,0.3]", *TINY_MODEL, *TINY_TRAIN,
        f"out_dir={out}", cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    sweep = read_csv(out / "precision_sweep.csv")
    assert len(sweep) == 5 and sum(r["chosen"] == "True" for r in sweep) == 1
    methods = {"linear", "blrhac_bayes", "blrhac_alpaca"}
    assert {r["method"] for r in read_csv(out / "adaptation.csv")} == methods
    assert {r["method"] for r in read_csv(out / "compute.csv")} == methods
    alpaca = json.loads((out / "small" / "models" / "transformer-prior_bayes" / "config.json").read_text())
    assert alpaca["loss"] == "marginal"  # the ALPaCA-style psi is pretrained with the marginal likelihood
    rows = read_csv(out / "asking.csv")
    assert len(rows) == 3 * 2 * 2 * 4  # methods x test splits x epsilons x episodes (warm-up included)
    for r in rows:
        assert abs(float(r["questions"]) + float(r["corrections"]) - float(r["interventions"])) < 1e-9
    summary = read_csv(out / "asking_summary.csv")
    assert len(summary) == 3 * 2 * 3
    for r in summary:
        assert float(r["interventions"]) >= float(r["interventions_no_asking"]) - 1e-9
        if r["ask_epsilon"] == "":
            assert float(r["questions"]) == 0 and float(r["interventions"]) == float(r["interventions_no_asking"])
    assert (out / "asking_test.png").is_file() and (out / "asking_test_far.png").is_file()
    # adaptation.csv: each method once without asking (ask_epsilon empty) and once per epsilon, the same people
    adaptation = read_csv(out / "adaptation.csv")
    own = {(r["method"], r["split"], r["episode"]): r for r in adaptation if r["ask_epsilon"] == ""}
    assert len(own) == 3 * 2 * 4 and all(float(r["questions"]) == 0 for r in own.values())
    for r in own.values():  # 5 placements per episode in small: every wrong one is a correction
        assert float(r["interventions"]) == pytest.approx(5 * (1 - float(r["accuracy"])), abs=1e-5)
    asked = [r for r in adaptation if r["ask_epsilon"] != ""]
    assert sorted({r["ask_epsilon"] for r in asked}) == ["0.1", "0.3"] and len(asked) == len(rows)
    by_key = {(r["method"], r["split"], r["ask_epsilon"], r["episode"]): r for r in rows}
    for r in asked:
        twin = by_key[(r["method"], r["split"], r["ask_epsilon"], r["episode"])]
        assert (r["questions"], r["interventions"], r["accuracy"]) == (twin["questions"], twin["interventions"], twin["accuracy"])
        assert float(r["interventions"]) >= float(own[(r["method"], r["split"], r["episode"])]["interventions"]) - 1e-5
    assert "blrhac_bayes: asks at eps 0.1  interventions" in proc.stdout and "error of its placements" in proc.stdout
    bad = run("adapt.py", "adapt.ask_epsilon=[1.5]", f"out_dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert bad.returncode == 2 and "adapt.ask_epsilon" in bad.stderr and not (tmp_path / "bad").exists()


def test_scale_curve_recipe_runs_one_study_per_budget_and_draws_the_references(tmp_path):
    out = tmp_path / "curve"
    proc = run("scale_curve.py", "env=small", "backbones=[shallow_linear]", "heads=[prior]", "budgets=[quick,wide]",
               *TINY_TRAIN, f"out_dir={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_csv(out / "scale_curve.csv")
    assert {r["budget"] for r in rows} == {"quick", "wide"} and (out / "scale_curve_small.png").is_file()
    assert {r["backbone"] for r in rows} == {"shallow_linear", "random", "population_mean", "mode_oracle"}
    refs = {(r["budget"], r["backbone"]): r["accuracy_choice"] for r in rows if r["head"] == "-"}
    assert all(refs[("quick", b)] == refs[("wide", b)] for b in ("random", "population_mean", "mode_oracle"))  # same data
    wide = json.loads((out / "wide" / "small" / "models" / "shallow_linear-prior" / "metrics.json").read_text())
    assert wide["signature"]["model"]["d_model"] == 64
    bad = run("scale_curve.py", "budgets=[huge]", f"out_dir={tmp_path / 'bad'}", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.startswith("error: budgets:") and not (tmp_path / "bad").exists()


@pytest.mark.cost(14)
def test_adapt_recipe_under_both_protocols_shares_the_runs_that_agree(tmp_path):
    """protocol=both: a protocol column in adaptation.csv and adaptation_switch.csv; Linear's stationary run is one
    run for every protocol but those with a theta_hat per step index (fact 12) or their pairs (fact 11), the Online
    Transformer's for every protocol
    that keeps our rack and padding; the authors' rack and their padding each train a psi of their own (facts 8
    and 1), and both together another; their blocks are runs of their own; the authors' protocol has figures of
    its own."""
    out = tmp_path / "adapt"
    proc = run(
        "adapt.py", "env=small", "adapt.methods=[linear,blrhac,online_transformer]", "adapt.num_people=4",
        "adapt.episodes=4", "adapt.switch_episode=2", "adapt.ot_lr=1e-3", "adapt.splits=[test]", "protocol=both", *TINY_MODEL, *TINY_TRAIN,
        f"out_dir={out}", cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_csv(out / "adaptation.csv")
    protocols = ["ours", "authors", "authors_history_padding", "authors_rack", "authors_warm_start", "authors_switch_alpha",
                 "authors_switch_schedule", "authors_ot_acting", "authors_theta_index", "authors_stationary_schedule",
                 "authors_finetune_loss", "authors_theta_loss"]
    assert list(dict.fromkeys(r["protocol"] for r in rows)) == protocols
    assert sorted(p.name for p in (out / "small" / "models").iterdir()) == [
        "transformer-prior", "transformer-prior-authors_future", "transformer-prior-first_sequence_rack",
        "transformer-prior-first_step", "transformer-prior-first_step-first_sequence_rack-authors_future"]
    config = json.loads((out / "small" / "models" / "transformer-prior-authors_future" / "config.json").read_text())
    assert config["loss"] == "authors_future"  # their theta loss (fact 14): psi of its own

    def curve(protocol, method, setting, split="test"):
        return [(r["episode"], r["accuracy"], int(r["people"])) for r in rows
                if (r["protocol"], r["method"], r["setting"], r["split"]) == (protocol, method, setting, split)]

    for protocol in protocols[1:]:
        if protocol not in ("authors", "authors_theta_index", "authors_stationary_schedule"):
            assert curve(protocol, "linear", "stationary") == curve("ours", "linear", "stationary")
    for method in ("linear", "blrhac", "online_transformer"):  # their pairs (fact 11): every stationary run its own
        assert curve("authors_stationary_schedule", method, "stationary") != curve("ours", method, "stationary")
        assert curve("authors_stationary_schedule", method, "nonstationary") == curve("ours", method, "nonstationary")
    assert {c[2] for c in curve("authors_stationary_schedule", "blrhac", "stationary")} == {4}  # a row per person
    for protocol in ("authors_warm_start", "authors_switch_alpha", "authors_switch_schedule"):
        assert curve(protocol, "online_transformer", "stationary") == curve("ours", "online_transformer", "stationary")
    for setting in ("stationary", "nonstationary"):  # their acting (fact 10): the Online Transformer's own run
        assert curve("authors_ot_acting", "online_transformer", setting) != curve("ours", "online_transformer", setting)
        for method in ("linear", "blrhac"):
            assert curve("authors_ot_acting", method, setting) == curve("ours", method, setting)
    for protocol in ("authors_warm_start", "authors_switch_alpha"):
        assert curve(protocol, "online_transformer", "nonstationary") == curve("ours", "online_transformer", "nonstationary")
    for setting in ("stationary", "nonstationary"):  # their fine-tuning loss (fact 13): the Online Transformer's alone
        assert curve("authors_finetune_loss", "online_transformer", setting) != curve("ours", "online_transformer", setting)
        for method in ("linear", "blrhac"):  # BLR-HAC's warm start of ours fine-tunes nothing
            assert curve("authors_finetune_loss", method, setting) == curve("ours", method, setting)
    for setting in ("stationary", "nonstationary"):  # psi pretrained with their theta loss (fact 14): every method with a psi
        # (BLR-HAC reads that psi too, its run of its own in test_reproduce; a tiny psi's theta_hat can give the
        # same decisions, the online steps of alpha 10 outweighing it from the first correction)
        assert curve("authors_theta_loss", "online_transformer", setting) != curve("ours", "online_transformer", setting)
        assert curve("authors_theta_loss", "linear", setting) == curve("ours", "linear", setting)
    for method in ("linear", "blrhac"):  # a theta_hat per step index (fact 12): their stationary evaluator only
        assert curve("authors_theta_index", method, "stationary") != curve("ours", method, "stationary")
        assert curve("authors_theta_index", method, "nonstationary") == curve("ours", method, "nonstationary")
    for setting in ("stationary", "nonstationary"):
        assert curve("authors_theta_index", "online_transformer", setting) == curve("ours", "online_transformer", setting)
    for setting in ("stationary", "nonstationary"):  # their rack or padding: psi is another model, shown its inputs
        for option in ("authors_rack", "authors_history_padding"):
            assert curve(option, "online_transformer", setting) != curve("ours", "online_transformer", setting)
            assert curve(option, "blrhac", setting) != curve("ours", "blrhac", setting)
            assert curve(option, "linear", setting) == curve("ours", "linear", setting)
    for option in ("authors_rack", "authors_history_padding"):  # the authors' psi has both
        assert curve("authors", "online_transformer", "stationary") != curve(option, "online_transformer", "stationary")
    assert curve("authors", "online_transformer", "nonstationary") != curve("authors_switch_schedule", "online_transformer", "nonstationary")
    assert curve("authors_warm_start", "blrhac", "stationary") != curve("ours", "blrhac", "stationary")
    # the blocks: 4 people are one block of 4 (3 switches) for BLR-HAC and Linear, two of 2 for the Online Transformer
    assert {c[2] for c in curve("authors_switch_schedule", "blrhac", "nonstationary")} == {3}
    assert {c[2] for c in curve("authors", "online_transformer", "nonstationary")} == {2}
    assert {c[2] for c in curve("ours", "blrhac", "nonstationary")} == {4}
    switch = read_csv(out / "adaptation_switch.csv")
    assert {(r["protocol"], r["method"]) for r in switch if r["split"] == "test"} == {
        (p, m) for p in protocols for m in ("linear", "blrhac", "online_transformer")}
    how = {(r["protocol"], r["method"]): r["switch"] for r in switch if r["split"] == "test"}
    assert how[("ours", "blrhac")] == "random" and how[("authors", "blrhac")] == "blocks of 4"
    assert how[("authors", "online_transformer")] == "blocks of 2"
    # fact 5: BLR-HAC's and Linear's switching runs as their evaluator scores them; every other run as it is
    for r in rows:
        if r["setting"] == "stationary" or r["method"] == "online_transformer":
            assert r["accuracy_authors"] == r["accuracy"], (r["protocol"], r["method"], r["setting"], r["episode"])
    theirs = [r for r in rows if r["setting"] == "nonstationary" and r["method"] != "online_transformer"]
    assert any(r["accuracy_authors"] != r["accuracy"] for r in theirs)
    assert all(r["drop_authors"] != "" for r in switch)
    assert (out / "adaptation_nonstationary_authors.png").is_file() and (out / "adaptation_stationary.png").is_file()


@pytest.mark.cost(30)
def test_reproduce_on_a_preset_whose_locations_hold_several_objects(tmp_path):
    """A preset file with capacities (3 shelves of 2 places, 5 objects per episode) through the real recipe:
    data, pretraining, Table 1 and both adaptation settings with the methods the issue names."""
    from capacity_presets import SHELVES_YAML

    preset = tmp_path / "shelves.yaml"
    preset.write_text(SHELVES_YAML)
    out = tmp_path / "out"
    proc = run(
        "reproduce.py", f"env={preset}", "backbones=[transformer]", "adapt.methods=[linear,blrhac,online_transformer,blrhac_bayes]",
        "adapt.num_people=8", "adapt.episodes=4", "adapt.switch_episode=2", "adapt.ot_batch=4", "adapt.sweep_people=3",
        "model.d_model=16", "model.history=8", "train.max_steps=20", "train.eval_interval=10", "train.eval_windows=64",
        "logger.backends=[csv]", "progress=false", "workers=1", f"out_dir={out}", cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert json.loads((out / "shelves" / "data" / "manifest.json").read_text())["preset"]["capacity"] == 2
    zero_shot = read_csv(out / "zero_shot.csv")
    assert {r["env"] for r in zero_shot} == {"shelves"}
    assert {(r["backbone"], r["head"]) for r in zero_shot} == {
        ("transformer", "prior"), ("transformer", "no_prior"), ("random", "-"), ("population_mean", "-")}
    assert all(0 <= float(r["accuracy"]) <= 1 for r in zero_shot)
    rows = read_csv(out / "adaptation.csv")
    assert {(r["setting"], r["method"]) for r in rows} == {
        (s, m) for s in ("stationary", "nonstationary") for m in ("linear", "blrhac", "online_transformer", "blrhac_bayes")}
    # a person's episode accuracy is a count of 5 decisions (N, not the 3 locations): means over 8 people of k / 5
    assert all(abs(float(r["accuracy"]) * 40 - round(float(r["accuracy"]) * 40)) < 1e-6 for r in rows)
    assert {r["method"] for r in read_csv(out / "adaptation_switch.csv")} == {"linear", "blrhac", "online_transformer", "blrhac_bayes"}
    assert (out / "report.md").is_file()
