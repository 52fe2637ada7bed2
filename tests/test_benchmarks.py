"""The benchmarks package and its recipe: config checks, each section's formatter, the JSON the recipe writes.

Only the env section (a fraction of a second at tiny settings) and the study section (4 participants against a
real server, a few seconds) are cheap enough to run for real here; every other section starts recipes in fresh
processes or times thousands of calls (tens of seconds to hours), so its formatter is fed a dict of exactly the
keys its ``run()`` returns, built by hand below.
"""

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
        "protocol_cost", "housekeep_cost",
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


LATENCY = {"median_us": 120.0, "p99_us": 340.0}


def _training_row(ratio):
    return {"recipe_samples_per_s": 900.0 * ratio, "recipe_logged_samples_per_s": 950.0, "bare_samples_per_s": 900.0,
            "pair_ratios": [ratio - 0.1, ratio, ratio + 0.05], "ratio": ratio, "met": ratio >= 0.87, "threads": 1,
            "recipe_recorded_threads": True, "decision_latency": LATENCY}


# By hand: each needs fresh recipe processes (training, zero_shot_wall, scale, load, main_job, protocol_cost), a server and
# thousands of HTTP requests (assistant) or tens of seconds of latency loops even on env small (adaptation).
HAND_BUILT = {
    "training": {
        "preset": "small", "steps": 100, "repeats": 3, "target_ratio": 0.87, "batch_size": 128, "eval_interval": 50, "met": False,
        "backbones": {"mlp": _training_row(0.95), "transformer": _training_row(0.8)},
    },
    "adaptation": {
        "bilinear_decision": {"preset": "large", **LATENCY},
        "adaptation": {
            "preset": "large",
            "decision_latency_after_warmup": {"blrhac": LATENCY, "online_transformer": LATENCY},
            "update_latency": {"blrhac": LATENCY, "online_transformer": LATENCY},
            "update_ratio_online_transformer_over_blrhac": 1.0,
            "person_steps_per_s": {"linear": 1e5, "blrhac": 5e4, "online_transformer_fused_attention": 100.0,
                                   "online_transformer": 113.0},
            "online_transformer_speedup_unfused_over_fused": 1.13,
            "people": {"linear": 100, "blrhac": 100, "online_transformer": 20},
        },
    },
    "zero_shot_wall": {"env": "small", "wall_s": 95.0},
    "scale": {
        "preset": "large", "steps": 4, "threads": 2, "micro_batch": 80, "matmul_peak_gflops": 100.0,
        "authors_code": {"samples_per_s": 7.0, "peak_rss_gib": 22.5}, "targets": {}, "model_gflops_per_sample": 1.5,
        "ours": {"samples_per_s": 25.0, "peak_rss_mib": 1500.0, "wall_s": 200.0, "fixed_s": 100.0, "mfu": 0.4},
        "bare": {"samples_per_s": 27.0, "peak_rss_mib": 1200.0, "forward_flops": 1e12, "mfu": 0.42},
        "speedup_over_authors": 3.6, "rss_over_authors": 0.065, "ours_over_bare": 0.93,
        "ddp": {"processes": 2, "threads_per_process": 1, "samples_per_s": 22.0, "peak_rss_mib_per_process": 900.0,
                "scaling_efficiency": 0.88},
        "met": {"speedup_over_authors": True, "peak_rss": True, "mfu": True},
    },
    "assistant": {
        **{f"serve/{key}": 1.0 for key in (
            "offered_corrections_per_s", "round_trip_ms_p50", "round_trip_ms_p99", "corrections_per_s", "late_ms_p99",
            "warmup_round_trip_ms_p50", "warmup_round_trip_ms_p99", "server_cpu_ms_per_correction",
            "warmup_server_cpu_ms_per_correction", "half_rate_round_trip_ms_p50", "half_rate_round_trip_ms_p99",
            "half_rate_corrections_per_s", "capacity_corrections_per_s", "saturated_round_trip_ms_p50",
            "rss_mib_live_sessions", "export_s")},
        **{f"serve/{key}": 10 for key in (
            "clients", "late_clicks", "half_rate_late_clicks", "durable_steps", "all_corrections", "live_sessions",
            "export_episodes")},
        "serve/preset": "large",
    },
    "load": {"env": "small", "competitors": 2, "quiet_s": 60.0, "loaded_s": 120.0, "slowdown": 2.0,
             "target_slowdown": 2.5, "met": True},
    "main_job": {"env": "small", "wall_s": 250.0, "stages": {"generate": 10.0, "pretrain": 200.0}, "total_s": 248.0,
                 "worker_s": {"models": 8, "pretraining": 100.0, "ours": 300.0, "others_only": 0.0, "rest": 90.0},
                 "target_s": 300.0, "met": True},
}
HAND_BUILT["protocol_cost"] = {
    "ours": HAND_BUILT["main_job"],
    "both": {**HAND_BUILT["main_job"], "total_s": 320.0,
             "worker_s": {"models": 36, "pretraining": 450.5, "ours": 310.0, "others_only": 186.2, "rest": 90.0}},
    "seconds": {"ours": 248.0, "both": 320.0}, "ratio": 320.0 / 248.0, "target_ratio": 1.5, "met": True,
}

HAND_BUILT["housekeep_cost"] = {
    "small": HAND_BUILT["main_job"],
    "housekeep_kitchen": {**HAND_BUILT["main_job"], "env": "housekeep_kitchen", "total_s": 400.0},
    "seconds": {"small": 248.0, "housekeep_kitchen": 400.0}, "ratio": 400.0 / 248.0, "target_ratio": 2.0, "met": True,
}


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
    text = section("protocol_cost").format(HAND_BUILT["protocol_cost"])
    assert "both, worker-seconds: 450.5 in 36 pretrainings, 310.0 in runs serving ours, 186.2 in runs serving only" in text


@pytest.mark.parametrize("name", sorted(HAND_BUILT))
def test_format_reads_the_run_dict(name):
    if missing_extra(name):
        pytest.skip(f"{name} needs the {EXTRAS[name][0]} extra")
    text = section(name).format(HAND_BUILT[name])
    assert isinstance(text, str) and text.strip()


def test_training_format_says_which_backbone_misses_the_target():
    text = section("training").format(HAND_BUILT["training"])
    assert "0.95" in text and "0.80" in text and "met False" in text
    assert "medians of 3 recipe/bare pairs" in text and "0.70 0.80 0.85" in text  # every pair's ratio beside the median


def test_main_job_format_without_timing_json():
    text = section("main_job").format({**HAND_BUILT["main_job"], "stages": None, "total_s": None})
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
