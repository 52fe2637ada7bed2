"""Sweeps: real hydra multiruns (basic and submitit_local launchers), the paper's sweep, summarize.py, wandb groups."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize
from omegaconf import OmegaConf

from blrhac_rl.agents.methods import ALPHA_SWEEP, OT_LR_SWEEP
from blrhac_rl.config import register_configs
from blrhac_rl.data.generate import generate_dataset
from blrhac_rl.errors import ConfigError, OutDirError
from blrhac_rl.locks import lock_path
from blrhac_rl.report.tables import read_csv
from blrhac_rl.studies.config import SummarizeConfig
from blrhac_rl.studies.sweep import summarize_sweep
from blrhac_rl.training.config import LoggerConfig
from recipe_process import StartedRecipe, run_recipe
from wandb_records import run_record as wandb_run

ROOT = Path(__file__).resolve().parents[2]
TINY = ["train.max_steps=10", "train.eval_interval=10", "train.eval_windows=64", "progress=false", "workers=1"]
TINY_ADAPT = ["env=small", "adapt.num_people=4", "adapt.episodes=2", "adapt.switch_episode=1", "model.d_model=16",
              "model.history=8", *TINY]
CSV = "logger.backends=[csv]"
WANDB = ["logger.backends=[wandb,csv]", "logger.log_env_packages=false"]


def run(recipe, *args, cwd, python=None):
    """The recipe as its own process; ``python``: a fresh interpreter with these arguments instead (a run that
    must not start from the warm one's imports)."""
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    if python is None:
        return run_recipe(recipe, *args, cwd=cwd, env=env)
    return subprocess.run([*python, str(ROOT / "recipes" / recipe), *args], capture_output=True, text=True, env=env, cwd=cwd)


def ok(proc):
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-3000:])
    return proc


def one_line_error(proc) -> str:
    assert proc.returncode == 2, (proc.stdout[-1000:], proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def jobs_of(sweep: Path) -> dict[str, Path]:
    return {p.parent.name: p.parent for p in sweep.glob("*/config.json")}


@pytest.mark.cost(5)
def test_pretrain_multirun_gives_each_job_its_out_dir_one_wandb_group_and_summarize_collects_it(tmp_path):
    args = ["--multirun", "seed=0", "optim.lr=1e-3,1e-4", *TINY, "train.eval_interval=5"]
    for line in ok(run("pretrain.py", *args, "train.interrupt_after=5", CSV, cwd=tmp_path)).stdout.splitlines():
        assert '"steps"' not in line, "a job was not interrupted"
    (sweep,) = (tmp_path / "results" / "sweeps").glob("pretrain-*")  # the default sweep dir
    ok(run("pretrain.py", *args, f"hydra.sweep.dir={sweep}", "resume=true", *WANDB, cwd=tmp_path))
    jobs = jobs_of(sweep)
    assert set(jobs) == {f"optim.lr={lr},seed=0,train.eval_interval=5,train.eval_windows=64,train.max_steps=10"
                         for lr in ("0.001", "0.0001")}  # result fields only: resume=true finds its job again
    lrs = set()
    for job in jobs.values():
        assert json.loads((job / "metrics.json").read_text())["steps"] == 10 and (job / "best.pt").is_file()
        lrs.add(json.loads((job / "config.json").read_text())["optim"]["lr"])
        (run_dir,) = (job / "wandb").glob("offline-run-*")
        record = wandb_run(run_dir)
        assert (record.run_group, record.job_type) == (sweep.name, "pretrain")
    assert lrs == {1e-3, 1e-4}
    assert [p.parent.name for p in (tmp_path / "results").glob("*/data/manifest.json")] == ["data"]  # one dataset, shared

    proc = ok(run("summarize.py", f"sweep_dir={sweep}", *WANDB, cwd=tmp_path))
    rows = read_csv(sweep / "summary.csv")
    assert sorted(float(r["optim.lr"]) for r in rows) == [1e-4, 1e-3]
    accuracy = {r["optim.lr"]: float(json.loads((sweep / r["job"] / "metrics.json").read_text())["best_eval_accuracy"]) for r in rows}
    assert {r["optim.lr"]: float(r["accuracy"]) for r in rows} == accuracy
    best = max(accuracy, key=lambda lr: (accuracy[lr], float(lr)))
    assert [r["optim.lr"] for r in rows if r["chosen"] == "True"] == [best]
    md = (sweep / "summary.md").read_text()
    assert "2 finished jobs of `recipes/pretrain.py`; swept: `optim.lr`." in md
    assert f"| small | pretrain | transformer-prior | optim.lr={float(best):g} |" in md
    assert (sweep / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"wrote {sweep}/summary.csv, {sweep}/summary.md, {sweep}/summary.png" in proc.stdout
    (run_dir,) = (sweep / "wandb").glob("offline-run-*")
    record = wandb_run(run_dir)
    assert (record.run_group, record.job_type) == (sweep.name, "summarize")


@pytest.mark.cost(10)
def test_submitit_local_runs_a_two_job_sweep_over_one_dataset(tmp_path):
    sweep = tmp_path / "sweep"
    ok(run("pretrain.py", "--multirun", "hydra/launcher=submitit_local", f"hydra.sweep.dir={sweep}", "seed=1",
           "optim.lr=1e-3,1e-4", *TINY, CSV, cwd=tmp_path))
    jobs = jobs_of(sweep)
    assert len(jobs) == 2
    for job in jobs.values():
        metrics = json.loads((job / "metrics.json").read_text())
        assert metrics["steps"] == 10 and (job / "best.pt").is_file()
    assert len(list((sweep / ".submitit").glob("*/*_result.pkl"))) == 2  # the jobs ran under submitit
    assert (tmp_path / "results" / "small-quick-seed1" / "data" / "manifest.json").is_file()
    assert not list(tmp_path.rglob(".*.lock"))


def test_a_run_waits_for_the_live_run_generating_the_same_dataset_then_reuses_it(tmp_path, capfd):
    data = tmp_path / "data"
    script = tmp_path / "hold.py"
    script.write_text("import time\nfrom blrhac_rl.locks import hold_out_dir\n"
                      f"with hold_out_dir({str(data)!r}):\n    print('held', flush=True)\n    time.sleep(3)\n")
    holder = StartedRecipe(str(script), cwd=tmp_path)  # another process, forked from the warm interpreter
    assert holder.wait_for("held\n") == "held\n"
    with pytest.raises(OutDirError, match=rf"in use by another run, PID {holder.pid} .*\(waited 1 s\)"):
        generate_dataset("small", "quick", 0, data, progress=False, wait_s=1)
    start = time.monotonic()
    generate_dataset("small", "quick", 0, data, progress=False, wait_s=60)
    assert time.monotonic() - start < 30 and (data / "manifest.json").is_file()
    assert holder.wait() == 0
    assert f"waiting up to 60 s for {data}: in use by PID {holder.pid}" in capfd.readouterr().err
    assert not lock_path(data).exists()


@pytest.mark.cost(6)
def test_the_paper_sweep_chooses_alpha_and_the_ot_lr_per_method_on_eval(tmp_path):
    sweep = tmp_path / "paper"
    ok(run("adapt.py", "--multirun", "+sweep=paper", f"hydra.sweep.dir={sweep}", *TINY_ADAPT, CSV, cwd=tmp_path))
    jobs = jobs_of(sweep)
    trials = {name.split(",")[0].removeprefix("+paper_trial=") for name in jobs}
    assert trials == {f"alpha{a:g}" for a in ALPHA_SWEEP} | {f"ot_lr{lr:.0e}" for lr in OT_LR_SWEEP}
    scored = {}
    for name, job in jobs.items():
        config = json.loads((job / "config.json").read_text())
        rows = read_csv(job / "adaptation.csv")
        assert {(r["split"], r["setting"]) for r in rows} == {("eval", "stationary")}  # never a test split
        assert config["compute"] is False and not (job / "compute.csv").exists()  # its jobs only choose settings
        assert not (job / "small").exists()  # its data and models are the sweep's, shared
        for method in {r["method"] for r in rows}:
            acc = [float(r["accuracy"]) for r in rows if r["method"] == method and int(r["episode"]) >= 1]
            value = config["adapt"]["ot_lr" if method == "online_transformer" else "lr"]
            scored.setdefault(method, {})[value] = sum(acc) / len(acc)
    assert {m: sorted(v) for m, v in scored.items()} == {
        "linear": sorted(ALPHA_SWEEP), "blrhac": sorted(ALPHA_SWEEP), "online_transformer": sorted(OT_LR_SWEEP)}
    shared = sweep / ".store" / "small"
    assert (shared / "data" / "manifest.json").is_file()
    assert [p.name for p in (shared / "models").iterdir() if p.is_dir()] == ["transformer-prior"]  # trained once

    proc = ok(run("summarize.py", f"sweep_dir={sweep}", CSV, cwd=tmp_path))
    md = (sweep / "summary.md").read_text()
    assert "7 finished jobs of `recipes/adapt.py`" in md
    for method, by_value in scored.items():
        best = max(by_value, key=lambda v: (round(by_value[v], 9), v))
        field = "adapt.ot_lr" if method == "online_transformer" else "adapt.lr"
        assert f"| small | stationary | {method} | {field}={best:g} |" in md, md
        assert f"{method}: {field}={best}" in proc.stdout
    rows = read_csv(sweep / "summary.csv")
    assert len(rows) == 3 * 2 + 4 and sum(r["chosen"] == "True" for r in rows) == 3


def launcher_config(*overrides):
    with initialize(version_base="1.3", config_path=None):
        cfg = compose(config_name="pretrain", overrides=list(overrides), return_hydra_config=True)
        return OmegaConf.to_container(cfg.hydra.launcher)


def test_the_slurm_launcher_carries_the_project_defaults_and_takes_overrides():
    register_configs()
    launcher = launcher_config("hydra/launcher=submitit_slurm", "hydra.launcher.partition=gpu", "hydra.launcher.gpus_per_node=2")
    assert launcher["_target_"].endswith("SlurmLauncher")
    assert {k: launcher[k] for k in ("partition", "gpus_per_node", "cpus_per_task", "mem_gb", "timeout_min")} == {
        "partition": "gpu", "gpus_per_node": 2, "cpus_per_task": 8, "mem_gb": 32, "timeout_min": 720}
    local = launcher_config("hydra/launcher=submitit_local")
    assert local["_target_"].endswith("LocalLauncher") and (local["timeout_min"], local["gpus_per_node"]) == (720, 0)


@pytest.mark.cost(6)
def test_a_submitit_launcher_without_the_cluster_extra_is_one_error_naming_the_fix(tmp_path):
    launcher = "submitit_slurm"
    hide = ("-c", "import sys, runpy; sys.modules['hydra_plugins.hydra_submitit_launcher'] = None; "
            "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')")
    proc = run("pretrain.py", "--multirun", f"hydra/launcher={launcher}", "seed=0,1", cwd=tmp_path, python=(sys.executable, *hide))
    line = one_line_error(proc)
    assert line == (f"error: hydra/launcher: {launcher} needs the cluster extra (hydra-submitit-launcher), which is not "
                    'installed; install it with pip install -e ".[cluster]"')
    assert not any(tmp_path.iterdir()), "work started before the launcher was checked"


def test_summarize_refuses_a_folder_that_is_not_a_sweep(tmp_path):
    (tmp_path / "run").mkdir()
    line = one_line_error(run("summarize.py", f"sweep_dir={tmp_path / 'run'}", cwd=tmp_path))
    assert line.startswith("error: sweep_dir: expected the folder of a --multirun run") and "holds no multirun.yaml" in line
    with pytest.raises(ValueError, match="sweep_dir: expected the folder of a --multirun run"):
        SummarizeConfig()
    (tmp_path / "run" / "multirun.yaml").write_text("hydra: {job: {name: pretrain}}\n")
    (tmp_path / "run" / "seed=0").mkdir()  # a job hydra made that has not started
    with pytest.raises(ConfigError, match=f"sweep_dir: {tmp_path / 'run'} holds no finished job"):
        summarize_sweep(SummarizeConfig(sweep_dir=str(tmp_path / "run"), logger=LoggerConfig(backends=[])))
