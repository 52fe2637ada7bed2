"""The benchmarks package and its recipe: config checks, the JSON the recipe writes, and every section's real
``run()`` at a tiny size (its config's sizes and the overrides of the recipes it starts), its ``met`` arithmetic
and its ``format``: the figures are not the target's, but the code that measures and judges them is the one
the README's targets table reads."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from blrhac_rl.benchmarks import EXTRAS, SECTIONS, section
from blrhac_rl.benchmarks import load as load_section
from blrhac_rl.benchmarks import main_job as main_job_section
from blrhac_rl.benchmarks.config import BenchmarkConfig
from blrhac_rl.errors import ConfigError

import recipe_process

ROOT = Path(__file__).resolve().parents[1]
ENV_TINY = ["sections=[env]", "seconds=0.05", "batch_size=64", "skip_paper=true"]


def run_recipe(*args, cwd):
    return recipe_process.run_recipe("benchmark.py", *args, cwd=cwd)


def missing_extra(name) -> bool:
    return name in EXTRAS and any(importlib.util.find_spec(m) is None for m in EXTRAS[name][1])


def one_line_error(proc) -> str:
    assert proc.returncode == 2, (proc.stdout[-1000:], proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def test_the_recipe_refuses_an_unknown_section_before_any_work(tmp_path):
    out = tmp_path / "b.json"
    line = one_line_error(run_recipe("sections=[env,bogus]", f"out={out}", cwd=tmp_path))
    assert line.startswith("error: sections: ") and "'bogus'" in line
    assert all(name in line for name in SECTIONS.names()), line
    assert not out.exists()


def test_the_recipe_writes_the_json(tmp_path):
    out = tmp_path / "b.json"
    proc = run_recipe(*ENV_TINY, f"out={out}", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads(out.read_text())
    assert set(results) == {"machine", "env"}
    assert {"cpus", "torch_threads", "torch"} <= set(results["machine"])
    for when in ("yardstick", "yardstick_after"):  # the machine's speed, beside every figure
        stick = results["machine"][when]
        assert set(stick) == {"python_loop_s", "matmul_gflops_1thread", "loadavg_1min"}
        assert stick["python_loop_s"] > 0 and stick["matmul_gflops_1thread"] > 0 and stick["loadavg_1min"] >= 0
    assert set(results["env"]["presets"]) == {"small", "medium", "large"}
    assert "paper_generation_large" not in results["env"]
    assert "env steps/s" in proc.stdout and f"wrote {out}" in proc.stdout


@pytest.mark.cost(6)
def test_sections_load_lazily():
    """Importing the package (or the recipes' configs) imports no section: a missing extra breaks only its own."""
    code = (
        "import sys, blrhac_rl.config, blrhac_rl.benchmarks\n"
        "print(sorted(m for m in sys.modules if m.startswith('blrhac_rl.benchmarks.')))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "['blrhac_rl.benchmarks.config']"


def test_every_section_has_run_and_format():
    assert SECTIONS.names() == [
        "env", "training", "adaptation", "zero_shot_wall", "scale", "assistant", "study", "load", "main_job",
        "protocol_cost", "headline_cost", "housekeep_cost",
    ]
    for name in SECTIONS:
        if missing_extra(name):
            continue
        module = section(name)
        assert callable(module.run) and callable(module.format), name


@pytest.mark.parametrize("overrides, match", [
    ({"sections": []}, "sections: expected at least one"),
    ({"sections": ["env", "env"]}, "sections: expected each section once"),
    ({"seconds": 0}, "seconds: "),
    ({"batch_size": 0}, "batch_size: "),
    ({"scale_preset": "nope"}, "scale_preset: unknown preset"),
    ({"scale_steps": 0}, "scale_steps: "),
    ({"training_steps": 0}, "training_steps: "),
    ({"training_repeats": 0}, "training_repeats: "),
    ({"training_backbones": ["resnet"]}, "training_backbones: unknown backbone 'resnet'"),
    ({"load_competitors": -1}, "load_competitors: "),
    ({"study_participants": 0}, "study_participants: "),
    ({"study_rate": 0}, "study_rate: "),
    ({"scale_micro_batch": 0}, "scale_micro_batch: "),
    ({"adaptation_preset": "attic"}, "adaptation_preset: unknown preset"),
    ({"adaptation_episodes": 1}, "adaptation_episodes: expected an integer >= 2"),
    ({"assistant_people": 10, "assistant_live_sessions": 20}, r"assistant_live_sessions: expected an integer >= 3 x assistant_people \(30\)"),
    ({"reproduce_overrides": ["headline"]}, "reproduce_overrides: expected key=value overrides, got 'headline'"),
])
def test_config_names_the_bad_field(overrides, match):
    with pytest.raises(ConfigError, match=match):
        BenchmarkConfig(**overrides)


def test_config_defaults_to_every_section_in_order():
    assert BenchmarkConfig().sections == SECTIONS.names()


def test_env_format_reads_what_run_returns():
    module = section("env")
    result = module.run(BenchmarkConfig(sections=["env"], seconds=0.05, batch_size=64, skip_paper=True))
    text = module.format(result)
    assert text.splitlines()[0].startswith("env steps/s") and all(f"  {p}" in text for p in ("small", "medium", "large"))
    paper = {"wall_s": 12.0, "peak_rss_mib": 900.0, "transitions": 25_000_000, "disk_mib": 800.0}
    assert "paper-scale large to disk: 25,000,000 transitions" in module.format({**result, "paper_generation_large": paper})


STUDY_KEYS = {f"study/{key}" for key in (
    "participants", "requests", "step_requests", "offered_requests_per_s", "achieved_requests_per_s",
    "overall_requests_per_s", "round_trip_ms_p50", "round_trip_ms_p99", "step_round_trip_ms_p50",
    "step_round_trip_ms_p99", "round_trip_ms_by_kind", "5xx", "4xx", "transport_errors", "unexpected_answers", "errors",
    "late_requests", "late_ms_p99", "acknowledged_corrections", "durable_steps", "db_corrections", "every_step_durable",
    "participants_done", "participants_done_durable", "server_errors", "wall_s", "server_rss_mib",
    "server_cpu_ms_per_request", "met", "target_round_trip_ms_p99")}


@pytest.mark.cost(7)
def test_study_runs_the_whole_flow_against_a_real_server():
    """The section for real at a small size: 4 simulated participants through consent, instructions, the practice,
    both conditions and the questionnaire against a real serve.py process; nothing refused, nothing lost."""
    if missing_extra("study"):
        pytest.skip(f"study needs the {EXTRAS['study'][0]} extra")
    module = section("study")
    result = module.run(BenchmarkConfig(sections=["study"], study_participants=4, study_rate=200.0))
    assert STUDY_KEYS <= set(result), sorted(STUDY_KEYS - set(result))
    assert result["study/5xx"] == result["study/transport_errors"] == result["study/4xx"] == 0, result["study/errors"]
    assert result["study/unexpected_answers"] == 0 and result["study/errors"] == result["study/server_errors"] == []
    # per participant: create, consent, instructions, 4 views, 5 episodes (1 practice + 2 x 2) of 8 objects: 9 steps each
    assert result["study/requests"] == 4 * (3 + 4 + 5 + 5 * 9 + 1) and result["study/step_requests"] == 4 * 5 * 9
    assert result["study/durable_steps"] == result["study/acknowledged_corrections"] == result["study/db_corrections"] == 4 * 5 * 8
    assert result["study/participants_done"] == result["study/participants_done_durable"] == 4
    assert result["study/met"]["no_5xx"] and result["study/met"]["every_step_durable"]
    assert 0 < result["study/round_trip_ms_p50"] <= result["study/round_trip_ms_p99"]
    assert set(result["study/round_trip_ms_by_kind"]) == {"participants", "consent", "instructions", "participant",
                                                          "episodes", "step", "questionnaire"}
    text = module.format(result)
    assert text.startswith("study flow (4 simulated participants") and "160 of 160 acknowledged corrections" in text


#: the main job at a tiny size: one model, Linear alone, the stationary setting (the sections' own arguments first)
REPRODUCE_TINY = [
    "backbones=[transformer]", "heads=[prior]", "model.d_model=8", "model.history=4", "train.max_steps=2",
    "train.eval_interval=2", "train.eval_windows=16", "adapt.num_people=2", "adapt.episodes=2", "adapt.switch_episode=1",
    "adapt.methods=[linear]", "setting=stationary", "logger.backends=[csv]", "logger.log_env_packages=false", "workers=1",
]
ZERO_SHOT_TINY = ["backbones=[shallow_linear]", "heads=[prior]", "model.d_model=8", "model.history=4", "train.max_steps=2",
                  "train.eval_interval=2", "train.eval_windows=16", "logger.log_env_packages=false", "workers=1"]


def tiny(section, **fields):
    """The config of one section, run at a tiny size: each figure measured for real, not at the target's size."""
    return BenchmarkConfig(sections=[section], **fields)


def run_section(name, cfg):
    """``run(cfg)`` of section ``name`` and what its ``format`` prints of it."""
    module = section(name)
    result = module.run(cfg)
    text = module.format(result)
    assert isinstance(text, str) and text.strip()
    return result, text


@pytest.mark.cost(25)
def test_training_runs_the_recipe_and_the_bare_loop_and_judges_each_backbone():
    result, text = run_section("training", tiny("training", training_steps=3, training_repeats=1,
                                                training_backbones=["shallow_linear"]))
    row = result["backbones"]["shallow_linear"]
    assert result["steps"] == 3 and result["repeats"] == 1 and len(row["pair_ratios"]) == 1
    assert row["recipe_samples_per_s"] > 0 and row["bare_samples_per_s"] > 0 and row["recipe_recorded_threads"]
    assert row["ratio"] == pytest.approx(row["recipe_samples_per_s"] / row["bare_samples_per_s"])
    assert row["met"] == (row["ratio"] >= result["target_ratio"]) and result["met"] == row["met"]
    assert f"met {result['met']}" in text and "medians of 1 recipe/bare pairs" in text
    assert " ".join(f"{x:.2f}" for x in row["pair_ratios"]) in text  # every pair's ratio beside the median


@pytest.mark.cost(8)
def test_adaptation_times_both_agents_and_the_batched_throughput():
    result, text = run_section("adaptation", tiny("adaptation", adaptation_preset="small", adaptation_people=3,
                                                  adaptation_ot_people=2, adaptation_episodes=2))
    adapt = result["adaptation"]
    lat = adapt["update_latency"]
    assert adapt["update_ratio_online_transformer_over_blrhac"] == pytest.approx(
        lat["online_transformer"]["median_us"] / lat["blrhac"]["median_us"])
    assert adapt["people"] == {"linear": 3, "blrhac": 3, "online_transformer": 2}
    assert all(rate > 0 for rate in adapt["person_steps_per_s"].values())
    assert result["bilinear_decision"]["preset"] == "small" and "update latency (small, batch 1)" in text


@pytest.mark.cost(15)
def test_zero_shot_wall_runs_the_recipe():
    result, text = run_section("zero_shot_wall", tiny("zero_shot_wall", zero_shot_overrides=ZERO_SHOT_TINY))
    assert result["models"] == 1 and result["wall_s"] > 0 and "(1 models)" in text


@pytest.mark.cost(40)
def test_scale_runs_the_recipe_the_bare_loop_and_ddp_and_says_the_authors_figure_is_stored():
    overrides = ["model.d_model=16", "model.num_layers=1", "model.num_heads=2", "model.history=8", "optim.batch_size=16",
                 "train.eval_windows=16", "logger.log_env_packages=false"]
    result, text = run_section("scale", tiny("scale", scale_preset="small", scale_steps=2, scale_micro_batch=8,
                                             pretrain_overrides=overrides))
    assert result["batch_size"] == 16 and result["bare"]["batch"] == 16  # the bare loop ran the recipe's model and batch
    assert result["speedup_over_authors"] == pytest.approx(result["ours"]["samples_per_s"] / 7.0)
    assert result["met"]["speedup_over_authors"] == (result["speedup_over_authors"] >= 3.0)
    assert result["met"]["peak_rss"] == (result["ours"]["peak_rss_mib"] <= 22.5 * 1024 / 10)
    assert result["met"]["mfu"] == (result["ours"]["mfu"] >= 0.35) and 0 < result["ours"]["mfu"]
    assert result["ddp"]["scaling_efficiency"] == pytest.approx(result["ddp"]["samples_per_s"] / result["ours"]["samples_per_s"])
    # the authors' row is a stored figure, labelled as one, with where and when it comes from
    line = next(line for line in text.splitlines() if line.lstrip().startswith("authors' code"))
    assert line.lstrip().startswith("authors' code *")
    assert "* stored: issue 10's figure for the authors' code" in text and "2026-12-15" in text and "not measured in this run" in text


@pytest.mark.cost(20)
def test_assistant_serves_simulated_people_and_exports():
    if missing_extra("assistant"):
        pytest.skip(f"assistant needs the {EXTRAS['assistant'][0]} extra")
    result, text = run_section("assistant", tiny("assistant", assistant_preset="small", assistant_people=2,
                                                 assistant_live_sessions=8, assistant_export_episodes=40))
    assert result["serve/clients"] == 2 and result["serve/live_sessions"] == 8 and result["serve/export_episodes"] == 40
    assert result["serve/durable_steps"] == result["serve/all_corrections"] > 0
    assert "assistant (small, 2 simulated people" in text and "export of 40 episodes" in text


@pytest.mark.cost(25)
def test_load_runs_the_study_quiet_and_beside_busy_processes():
    result, text = run_section("load", tiny("load", load_competitors=1, zero_shot_overrides=ZERO_SHOT_TINY))
    assert result["competitors"] == 1 and result["quiet_s"] > 0 and result["loaded_s"] > 0
    assert result["slowdown"] == pytest.approx(result["loaded_s"] / result["quiet_s"])
    assert result["met"] == (result["slowdown"] <= result["target_slowdown"])
    assert f"met {result['met']}" in text and "beside 1 busy CPU process " in text


@pytest.mark.cost(15)
def test_main_job_runs_the_reproduction_and_reads_its_timing(tmp_path):
    result, text = run_section("main_job", tiny("main_job", reproduce_overrides=REPRODUCE_TINY, runs_dir=str(tmp_path)))
    assert result["met"] == (result["wall_s"] <= result["target_s"])
    assert set(result["stages"]) >= {"generate", "pretrain + Table 1", "adaptation", "report"}
    assert result["worker_s"]["models"] == 3  # transformer/prior, and the headline's under their protocol and padding
    assert (tmp_path / "main_job" / "report.md").is_file() and f"met {result['met']}" in text
    assert "total (timing.json)" in text


@pytest.mark.cost(45)
def test_protocol_cost_runs_ours_and_both_and_judges_the_ratio():
    result, text = run_section("protocol_cost", tiny("protocol_cost", reproduce_overrides=REPRODUCE_TINY))
    assert result["seconds"] == {name: result[name]["total_s"] for name in ("ours", "both")}
    assert result["ratio"] == pytest.approx(result["seconds"]["both"] / result["seconds"]["ours"])
    assert result["met"] == (result["ratio"] <= 1.5)
    assert result["both"]["worker_s"]["models"] > result["ours"]["worker_s"]["models"]
    assert f"= {result['ratio']:.2f}x (target <= 1.5x): met {result['met']}" in text


@pytest.mark.cost(30)
def test_headline_cost_runs_the_main_job_without_and_with_its_headline(tmp_path):
    result, text = run_section("headline_cost", tiny("headline_cost", reproduce_overrides=REPRODUCE_TINY,
                                                     runs_dir=str(tmp_path)))
    assert result["seconds"] == {name: result[name]["total_s"] for name in ("without", "with")}
    assert result["ratio"] == pytest.approx(result["seconds"]["with"] / result["seconds"]["without"])
    assert result["met"] == (result["ratio"] <= 1.3)
    assert (result["without"]["worker_s"]["models"], result["with"]["worker_s"]["models"]) == (1, 3)
    assert "## Headline" in (tmp_path / "headline_with" / "report.md").read_text()
    assert "## Headline" not in (tmp_path / "headline_without" / "report.md").read_text()
    assert f"= {result['ratio']:.2f}x (target <= 1.3x): met {result['met']}" in text
    assert "pretraining worker-seconds:" in text and "in 1 models without" in text

@pytest.mark.cost(30)
def test_housekeep_cost_runs_the_kitchen_and_small_side_by_side(tmp_path):
    result, text = run_section("housekeep_cost", tiny("housekeep_cost", reproduce_overrides=REPRODUCE_TINY,
                                                      runs_dir=str(tmp_path)))
    assert result["seconds"] == {name: result[name]["total_s"] for name in ("small", "housekeep_kitchen")}
    assert result["ratio"] == pytest.approx(result["seconds"]["housekeep_kitchen"] / result["seconds"]["small"])
    assert result["met"] == (result["ratio"] <= 2.0)
    assert (tmp_path / "cost_housekeep_kitchen" / "report.md").is_file()
    assert f"= {result['ratio']:.2f}x (target <= 2.0x): met {result['met']}" in text


def test_worker_seconds_split_a_runs_jobs_by_the_protocols_they_serve():
    timing = {"pretraining": {"small/a": 10.0, "small/b": 2.5}, "jobs": [
        {"method": "online_transformer", "split": "eval", "seconds": 4.0},  # an lr sweep job serves no protocol
        {"method": "linear", "split": "test", "protocols": "ours+authors_rack", "seconds": 1.5},
        {"method": "online_transformer", "split": "test", "protocols": "ours", "seconds": 30.0},
        {"method": "online_transformer", "split": "test", "protocols": "authors_rack", "seconds": 28.0},
        {"method": "blrhac", "split": "test", "protocols": "authors+authors_warm_start", "seconds": 2.0},
        {"method": "compute.csv", "seconds": 3.0},
    ]}
    assert main_job_section.worker_seconds(timing) == {"models": 2, "pretraining": 12.5, "ours": 31.5, "others_only": 30.0,
                                                       "rest": 7.0}


def test_main_job_format_without_timing_json():
    result = {"env": "small", "wall_s": 250.0, "stages": None, "total_s": None, "worker_s": None, "target_s": 300.0,
              "met": True}
    text = section("main_job").format(result)
    assert "met True" in text and "no timing.json" in text


def test_load_kills_its_competitors_when_the_loaded_run_fails(monkeypatch):
    started, original = [], load_section.busy_processes

    def busy(n):
        procs = original(n)
        started.extend(procs)
        return procs

    def timed_run(cmd, env=None):
        if "zero_shot.py" in cmd[1] and "loaded" in cmd[-1]:
            assert len(started) == 2 and all(p.poll() is None for p in started)  # running beside the loaded run
            raise RuntimeError("the loaded run crashed")
        return 1.0

    monkeypatch.setattr(load_section, "busy_processes", busy)
    monkeypatch.setattr(load_section, "timed_run", timed_run)
    monkeypatch.setattr(load_section.shutil, "copytree", lambda src, dst: None)
    with pytest.raises(RuntimeError, match="loaded run crashed"):
        load_section.load_benchmark(competitors=2)
    assert len(started) == 2 and all(p.poll() is not None for p in started)
