"""What the report's headline costs the main job (issue 40): ``recipes/reproduce.py env=small scale=quick`` with
``headline=false`` (the main job before the headline: the same stages, models and CSVs) and with the headline
(its default: Table 1's two prior cells also under the authors' protocol and their padding alone), each from
scratch, back to back in one run, and the ratio of their run times (``timing.json`` totals; wall seconds when a
run records none)."""

from __future__ import annotations

from pathlib import Path

from .main_job import main_job_benchmark

#: the main job with its headline within this multiple of the main job without it
TARGET_RATIO = 1.3


def run(cfg) -> dict:
    keep = (lambda name: str(Path(cfg.runs_dir) / f"headline_{name}")) if cfg.runs_dir else (lambda name: "")
    without = main_job_benchmark("small", extra=("headline=false", *cfg.reproduce_overrides), keep=keep("without"))
    with_it = main_job_benchmark("small", extra=("headline=true", *cfg.reproduce_overrides), keep=keep("with"))
    seconds = {name: r["total_s"] or r["wall_s"] for name, r in (("without", without), ("with", with_it))}
    ratio = seconds["with"] / seconds["without"]
    return {"without": without, "with": with_it, "seconds": seconds, "ratio": ratio, "target_ratio": TARGET_RATIO,
            "met": ratio <= TARGET_RATIO}


def format(result: dict) -> str:
    lines = [
        f"the main job with its headline vs without (recipes/reproduce.py env=small scale=quick, headline=true / "
        f"headline=false, from scratch, back to back): {result['seconds']['with']:.0f} s vs "
        f"{result['seconds']['without']:.0f} s = {result['ratio']:.2f}x (target <= {result['target_ratio']:.1f}x): "
        f"met {result['met']}"
    ]
    for name in ("without", "with"):
        stages = result[name]["stages"] or {}
        lines.append(f"  {name}: " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in stages.items()))
    work = {name: result[name].get("worker_s") for name in ("without", "with")}
    if all(work.values()):
        lines.append(f"  pretraining worker-seconds: {work['without']['pretraining']:.1f} in {work['without']['models']} "
                     f"models without, {work['with']['pretraining']:.1f} in {work['with']['models']} with the headline")
    return "\n".join(lines)
