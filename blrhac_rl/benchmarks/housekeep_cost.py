"""What a Housekeep preset costs against the paper's small env (issue 41): ``recipes/reproduce.py
env=housekeep_kitchen scale=quick`` and ``env=small scale=quick``, each from scratch in one run, and the ratio of
their run times (``timing.json`` totals; wall seconds when a run records none)."""

from __future__ import annotations

from .main_job import side_by_side, side_by_side_lines

#: the Housekeep kitchen's main job within this multiple of the small env's
TARGET_RATIO = 2.0
#: the preset measured against ``small``: the Housekeep preset with the most receptacles
PRESET = "housekeep_kitchen"


def run(cfg) -> dict:
    return side_by_side(cfg, "cost", {"small": ("small", ()), PRESET: (PRESET, ())}, TARGET_RATIO)


def format(result: dict) -> str:
    lines = side_by_side_lines(
        result, f"{PRESET} vs small (recipes/reproduce.py env=... scale=quick, from scratch, side by side)", ("small", PRESET))
    for name in ("small", PRESET):
        work = result[name].get("worker_s")
        if work:
            lines.append(f"  {name}, worker-seconds: {work['pretraining']:.1f} in {work['models']} pretrainings, "
                         f"{work['ours'] + work['others_only']:.1f} in the protocol runs, {work['rest']:.1f} in the "
                         "sweeps and the accounting")
    return "\n".join(lines)
