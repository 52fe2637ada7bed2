"""The README's main job, ``recipes/reproduce.py env=small scale=quick``, from scratch in a fresh process: its
wall time, and its stage times when the run records them (``<out_dir>/timing.json``)."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from .common import recipe_command, timed_run

#: the whole main job within this many seconds
TARGET_S = 300.0
#: what reproduce writes into its out_dir: ``{"stages": {name: seconds}, "total_s": seconds}``
TIMING_FILE = "timing.json"


def main_job_benchmark(env: str = "small", seed: int = 0, extra: tuple[str, ...] = (), keep: str = "") -> dict:
    """Wall seconds of ``recipes/reproduce.py env=<env> scale=quick`` in an empty temp out_dir, and the stages
    of its ``timing.json`` (None when it writes none); ``extra``: more overrides; ``keep``: run into this new
    folder instead, and leave it there (its report and tables)."""
    with tempfile.TemporaryDirectory() as tmp:
        out_dir = Path(keep) if keep else Path(tmp) / "reproduce"
        wall = timed_run(recipe_command("reproduce", f"env={env}", "scale=quick", f"seed={seed}", f"out_dir={out_dir}",
                                        "progress=false", *extra))
        timing = out_dir / TIMING_FILE
        recorded = json.loads(timing.read_text()) if timing.is_file() else {}
    return {"env": env, "wall_s": wall, "stages": recorded.get("stages"), "total_s": recorded.get("total_s"),
            "worker_s": worker_seconds(recorded) if recorded else None, "target_s": TARGET_S, "met": wall <= TARGET_S}


def worker_seconds(timing: dict) -> dict:
    """Where a run's worker time went, from its ``timing.json``: its pretrainings (and how many), its study runs
    that serve our protocol, those that serve only other protocols (``protocol=both``'s own cost), and the rest
    (the sweeps on eval, the compute accounting)."""
    pretraining = timing.get("pretraining", {})
    out = {"models": len(pretraining), "pretraining": sum(pretraining.values()), "ours": 0.0, "others_only": 0.0,
           "rest": 0.0}
    for job in timing.get("jobs", []):
        served = job.get("protocols")
        bucket = "rest" if served is None else "ours" if "ours" in served.split("+") else "others_only"
        out[bucket] += job["seconds"]
    return {key: value if key == "models" else round(value, 1) for key, value in out.items()}


def run(cfg) -> dict:
    return main_job_benchmark("small", extra=tuple(cfg.reproduce_overrides),
                              keep=str(Path(cfg.runs_dir) / "main_job") if cfg.runs_dir else "")


def side_by_side(cfg, prefix: str, runs: dict[str, tuple[str, tuple[str, ...]]], target_ratio: float) -> dict:
    """Two main jobs from scratch, back to back in one run (``runs``: name -> (env, overrides), the baseline
    first; ``cfg.reproduce_overrides`` appended to both), and the ratio of the second's run time to the first's
    (``timing.json`` totals; wall seconds when a run records none). ``cfg.runs_dir`` keeps them as
    ``<prefix>_<name>``."""
    keep = (lambda name: str(Path(cfg.runs_dir) / f"{prefix}_{name}")) if cfg.runs_dir else (lambda name: "")
    results = {name: main_job_benchmark(env, extra=(*extra, *cfg.reproduce_overrides), keep=keep(name))
               for name, (env, extra) in runs.items()}
    seconds = {name: r["total_s"] or r["wall_s"] for name, r in results.items()}
    base, other = list(runs)
    ratio = seconds[other] / seconds[base]
    return {**results, "seconds": seconds, "ratio": ratio, "target_ratio": target_ratio, "met": ratio <= target_ratio}


def side_by_side_lines(result: dict, what: str, names: tuple[str, str]) -> list[str]:
    """The verdict line of :func:`side_by_side` (``what``: the comparison in words) and each run's stages."""
    base, other = names
    lines = [f"{what}: {result['seconds'][other]:.0f} s vs {result['seconds'][base]:.0f} s = {result['ratio']:.2f}x "
             f"(target <= {result['target_ratio']:.1f}x): met {result['met']}"]
    for name in names:
        stages = result[name]["stages"] or {}
        lines.append(f"  {name}: " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in stages.items()))
    return lines


def format(result: dict) -> str:
    lines = [
        f"main job (recipes/reproduce.py env={result['env']} scale=quick from scratch): {result['wall_s']:.0f} s "
        f"(target <= {result['target_s']:.0f} s): met {result['met']}"
    ]
    if result["stages"]:
        total = "total (timing.json)"
        width = max(len(name) for name in [*result["stages"], total])
        lines += [f"  {name:<{width}} {seconds:>7.1f} s" for name, seconds in result["stages"].items()]
        if result["total_s"] is not None:
            lines.append(f"  {total:<{width}} {result['total_s']:>7.1f} s")
    else:
        lines.append(f"  (no {TIMING_FILE} in the run's out_dir: stage times not recorded)")
    return "\n".join(lines)
