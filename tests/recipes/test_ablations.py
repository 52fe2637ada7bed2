"""The worked ablation of docs/ablations.md from the command line, tiny: a loss and a rule with their settings
through the studies, their identity in every output, and wandb runs (read back from the offline files) that a
dashboard compares: one group per study or sweep, job types that say what each run is, the whole config, charts."""

import json
import os

import pytest

from blrhac_rl.report.tables import read_csv
from recipe_process import run_recipe
from wandb_records import config, history, offline_runs, run_record

TINY = ["model.d_model=16", "model.history=8", "train.max_steps=10", "train.eval_interval=5", "train.eval_windows=64",
        "train.log_interval=5", "progress=false", "workers=1"]
WANDB = ["logger.backends=[wandb,csv]", "logger.log_env_packages=false"]
TINY_ADAPT = ["env=small", "adapt.num_people=4", "adapt.episodes=2", "adapt.switch_episode=1", *TINY]
SMOOTH = "bc_smooth@epsilon=0.1"


def run(recipe, *args, cwd):
    proc = run_recipe(recipe, *args, cwd=cwd, env={**os.environ, "WANDB_MODE": "offline"})
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-3000:])
    return proc


def runs_by_type(folder):
    out = {}
    for path in offline_runs(folder):
        out.setdefault(run_record(path).job_type, []).append(path)
    return out


@pytest.mark.cost(4)
def test_table1_with_both_losses_in_one_command_and_its_dashboard(tmp_path):
    out = tmp_path / "table1"
    run("zero_shot.py", "env=small", "backbones=[mlp]", "heads=[prior]", "losses=[bc,{name:bc_smooth,epsilon:0.1}]",
        *TINY, *WANDB, f"out_dir={out}", cwd=tmp_path)
    rows = [r for r in read_csv(out / "zero_shot.csv") if r["backbone"] == "mlp"]
    assert [r["loss"] for r in rows] == ["bc"] * 4 + [SMOOTH] * 4
    assert sorted(p.name for p in (out / "small" / "models").iterdir()) == ["mlp-prior", f"mlp-prior-{SMOOTH}"]
    assert f"| small | mlp/prior |" in (out / "zero_shot.md").read_text()

    runs = runs_by_type(out)  # every run of the study in <out_dir>/wandb, one group: the out_dir's name
    assert sorted(runs) == ["pretrain", "zero_shot"] and len(runs["pretrain"]) == 2
    assert {run_record(p).run_group for ps in runs.values() for p in ps} == {out.name}
    pretrainings = {config(p)["loss"]: p for p in runs["pretrain"]}
    assert sorted(pretrainings) == ["bc", SMOOTH]
    assert run_record(pretrainings[SMOOTH]).display_name == f"pretrain-small-mlp-prior-{SMOOTH}-seed0"
    for path in runs["pretrain"]:  # every metric the loss returns, under train/
        logged = set().union(*history(path))
        assert {"train/loss", "train/accuracy", "train/entropy", "train/nll", "eval/accuracy"} <= logged
        assert config(path)["preset"]["num_locations"] == 5 and config(path)["env"] == "small"
    (table,) = runs["zero_shot"]
    recorded = config(table)
    assert recorded["losses"] == ["bc", SMOOTH] and recorded["preset"]["name"] == "small" and "packages" not in recorded
    cells = set().union(*history(table))
    assert {"zero_shot/small/test/zero_shot/mlp-prior/accuracy", f"zero_shot/small/test/zero_shot/mlp-prior/{SMOOTH}/accuracy",
            "zero_shot/small/test_far/with_history/random/accuracy"} <= cells

    bad = run_recipe("pretrain.py", "loss={name:bc_smooth,epsilon:1.5}", cwd=tmp_path, env=dict(os.environ))
    assert bad.returncode == 2 and bad.stderr.strip().splitlines() == [
        "error: loss.epsilon: expected a finite number >= 0.0 and < 1.0, got 1.5"]


@pytest.mark.cost(5)
def test_the_adaptation_figure_with_both_rules_in_one_command_and_its_dashboard(tmp_path):
    out = tmp_path / "rules"
    run("adapt.py", *TINY_ADAPT, "setting=stationary", "adapt.methods=[linear,blrhac,{name:blrhac,update:normalised}]",
        *WANDB, f"out_dir={out}", cwd=tmp_path)
    rows = read_csv(out / "adaptation.csv")
    assert {(r["method"], r["update"], r["loss"]) for r in rows} == {
        ("linear", "perceptron", "-"), ("blrhac", "perceptron", "bc"), ("blrhac@update=normalised", "normalised", "bc")}
    assert {(r["method"], r["update"]) for r in read_csv(out / "compute.csv")} == {
        ("linear", "perceptron"), ("blrhac", "perceptron"), ("blrhac@update=normalised", "normalised")}
    assert (out / "adaptation_stationary.png").is_file()  # the variant is drawn beside BLR-HAC, in the paper's figure
    assert [p.name for p in (out / "small" / "models").iterdir()] == ["transformer-prior"]  # one psi for both rules

    runs = runs_by_type(out)
    assert sorted(runs) == ["adapt", "pretrain"]  # the pretraining inside the study is filed as one
    (adapt,) = runs["adapt"]
    recorded = config(adapt)
    assert recorded["adapt"]["methods"] == ["linear", "blrhac", "blrhac@update=normalised"]
    assert recorded["adapt"]["update"] == "perceptron" and recorded["setting"] == "stationary"
    curves = history(adapt)
    for method in ("linear", "blrhac", "blrhac@update=normalised"):  # one series per method, over the episodes
        key = f"adapt/small/test/stationary/{method}/accuracy"
        assert [row[f"adapt/small/test/stationary/{method}/step"] for row in curves if key in row] == [1, 2]
    assert {run_record(p).run_group for ps in runs.values() for p in ps} == {out.name}


@pytest.mark.cost(6)
def test_a_sweep_with_an_absolute_store_keeps_its_jobs_flat_and_one_sync_line_finds_every_run(tmp_path):
    store = tmp_path / "elsewhere" / "store"  # an absolute path: its slashes would nest the jobs' folders
    sweep = tmp_path / "sweep"
    run("adapt.py", "--multirun", *TINY_ADAPT, "setting=stationary", "adapt.splits=[eval]", "adapt.methods=[blrhac]",
        "adapt.update=perceptron,normalised", f"store_dir={store}", f"hydra.sweep.dir={sweep}", *WANDB, "compute=false",
        cwd=tmp_path)
    jobs = sorted(p.parent.name for p in sweep.glob("*/config.json"))
    assert len(jobs) == 2 and all(name.startswith("adapt.episodes=2,adapt.methods=[blrhac],") for name in jobs), jobs
    assert not any("store_dir" in name or str(tmp_path) in name for name in jobs)
    assert all(len(name) <= 200 for name in jobs)  # too long for a file name: its start and a digest of the whole
    found = sorted(sweep.glob("*/wandb/offline-run-*"))  # the README's `wandb sync <sweep>/*/wandb/offline-run-*`
    types = sorted(run_record(p).job_type for p in found)
    assert types == ["adapt", "adapt", "pretrain"]  # psi trained once, in the store, by the first job that needed it
    assert {run_record(p).run_group for p in found} == {sweep.name}
    assert (store / "small" / "models" / "transformer-prior" / "best.pt").is_file()

    run("summarize.py", f"sweep_dir={sweep}", "logger.backends=[csv]", cwd=tmp_path)
    summary = read_csv(sweep / "summary.csv")
    assert {(r["method"], r["update"], r["chosen"]) for r in summary} == {
        ("blrhac", "perceptron", "True"), ("blrhac", "normalised", "True")}  # two arms, never candidates of one choice
    assert list(summary[0])[-2:] == ["loss", "update"]
    assert (sweep / "summary.png").read_bytes()[:4] == b"\x89PNG"
