"""What a Housekeep preset costs against the paper's small env (issue 41): ``recipes/reproduce.py
env=housekeep_kitchen scale=quick`` and ``env=small scale=quick``, each from scratch in one run, and the ratio of
their run times (``timing.json`` totals; wall seconds when a run records none)."""

from __future__ import annotations

from pathlib import Path

from .main_job import main_job_benchmark

#: the Housekeep kitchen's main job within this multiple of the small env's
TARGET_RATIO = 2.0
#: the preset measured against ``small``: the Housekeep preset with the most receptacles
PRESET = "housekeep_kitchen"


def run(cfg) -> dict:
    keep = (lambda name: str(Path(cfg.runs_dir) / f"cost_{name}")) if cfg.runs_dir else (lambda name: "")
    small = main_job_benchmark("small", extra=tuple(cfg.reproduce_overrides), keep=keep("small"))
    housekeep = main_job_benchmark(PRESET, extra=tuple(cfg.reproduce_overrides), keep=keep(PRESET))
    seconds = {name: r["total_s"] or r["wall_s"] for name, r in (("small", small), (PRESET, housekeep))}
    ratio = seconds[PRESET] / seconds["small"]
    return {"small": small, PRESET: housekeep, "seconds": seconds, "ratio": ratio, "target_ratio": TARGET_RATIO,
            "met": ratio <= TARGET_RATIO}


def format(result: dict) -> str:
    lines = [
        f"{PRESET} vs small (recipes/reproduce.py env=... scale=quick, from scratch, side by side): "
        f"{result['seconds'][PRESET]:.0f} s vs {result['seconds']['small']:.0f} s = {result['ratio']:.2f}x "
        f"(target <= {result['target_ratio']:.1f}x): met {result['met']}"
    ]
    for name in ("small", PRESET):
        stages = result[name]["stages"] or {}
        lines.append(f"  {name}: " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in stages.items()))
        work = result[name].get("worker_s")
        if work:
            lines.append(f"  {name}, worker-seconds: {work['pretraining']:.1f} in {work['models']} pretrainings, "
                         f"{work['ours'] + work['others_only']:.1f} in the protocol runs, {work['rest']:.1f} in the "
                         "sweeps and the accounting")
    return "\n".join(lines)
