"""What the authors' protocol costs on top of ours (issue 16): the README's main job with ``protocol=ours`` and
with ``protocol=both`` (ours, the authors', each of their options alone), each from scratch in one run, and
the ratio of their run times (``timing.json`` totals; wall seconds when a run records none)."""

from __future__ import annotations

from pathlib import Path

from .main_job import main_job_benchmark

#: protocol=both within this multiple of protocol=ours
TARGET_RATIO = 1.5


def run(cfg) -> dict:
    keep = (lambda name: str(Path(cfg.runs_dir) / f"protocol_{name}")) if cfg.runs_dir else (lambda name: "")
    ours = main_job_benchmark("small", extra=("protocol=ours", *cfg.reproduce_overrides), keep=keep("ours"))
    both = main_job_benchmark("small", extra=("protocol=both", *cfg.reproduce_overrides), keep=keep("both"))
    seconds = {name: r["total_s"] or r["wall_s"] for name, r in (("ours", ours), ("both", both))}
    ratio = seconds["both"] / seconds["ours"]
    return {"ours": ours, "both": both, "seconds": seconds, "ratio": ratio, "target_ratio": TARGET_RATIO,
            "met": ratio <= TARGET_RATIO}


def format(result: dict) -> str:
    lines = [
        f"protocol=both vs protocol=ours (recipes/reproduce.py env=small scale=quick, from scratch): "
        f"{result['seconds']['both']:.0f} s vs {result['seconds']['ours']:.0f} s = {result['ratio']:.2f}x "
        f"(target <= {result['target_ratio']:.1f}x): met {result['met']}"
    ]
    for name in ("ours", "both"):
        stages = result[name]["stages"] or {}
        lines.append(f"  {name}: " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in stages.items()))
    for name in ("ours", "both"):
        work = result[name].get("worker_s")
        if work:
            lines.append(f"  {name}, worker-seconds: {work['pretraining']:.1f} in {work['models']} pretrainings, "
                         f"{work['ours']:.1f} in runs serving ours, {work['others_only']:.1f} in runs serving only "
                         f"the authors' protocol or its options, {work['rest']:.1f} in the sweeps and the accounting")
    return "\n".join(lines)
