"""What the authors' protocol costs on top of ours (issue 16): the README's main job with ``protocol=ours`` and
with ``protocol=both`` (ours, the authors', each of their options alone), each from scratch in one run, and
the ratio of their run times (``timing.json`` totals; wall seconds when a run records none)."""

from __future__ import annotations

from .main_job import side_by_side, side_by_side_lines

#: protocol=both within this multiple of protocol=ours
TARGET_RATIO = 1.5


def run(cfg) -> dict:
    return side_by_side(cfg, "protocol", {"ours": ("small", ("protocol=ours",)), "both": ("small", ("protocol=both",))},
                        TARGET_RATIO)


def format(result: dict) -> str:
    lines = side_by_side_lines(
        result, "protocol=both vs protocol=ours (recipes/reproduce.py env=small scale=quick, from scratch)", ("ours", "both"))
    for name in ("ours", "both"):
        work = result[name].get("worker_s")
        if work:
            lines.append(f"  {name}, worker-seconds: {work['pretraining']:.1f} in {work['models']} pretrainings, "
                         f"{work['ours']:.1f} in runs serving ours, {work['others_only']:.1f} in runs serving only "
                         f"the authors' protocol or its options, {work['rest']:.1f} in the sweeps and the accounting")
    return "\n".join(lines)
