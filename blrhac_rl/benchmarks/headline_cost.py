"""What the report's headline costs the main job (issue 40): ``recipes/reproduce.py env=small scale=quick`` with
``headline=false`` (the main job before the headline: the same stages, models and CSVs) and with the headline
(its default: Table 1's two prior cells also under the authors' protocol and their padding alone), each from
scratch, back to back in one run, and the ratio of their run times (``timing.json`` totals; wall seconds when a
run records none)."""

from __future__ import annotations

from .main_job import side_by_side, side_by_side_lines

#: the main job with its headline within this multiple of the main job without it
TARGET_RATIO = 1.3


def run(cfg) -> dict:
    return side_by_side(cfg, "headline", {"without": ("small", ("headline=false",)), "with": ("small", ("headline=true",))},
                        TARGET_RATIO)


def format(result: dict) -> str:
    lines = side_by_side_lines(result, "the main job with its headline vs without (recipes/reproduce.py env=small "
                               "scale=quick, headline=true / headline=false, from scratch, back to back)", ("without", "with"))
    work = {name: result[name].get("worker_s") for name in ("without", "with")}
    if all(work.values()):
        lines.append(f"  pretraining worker-seconds: {work['without']['pretraining']:.1f} in {work['without']['models']} "
                     f"models without, {work['with']['pretraining']:.1f} in {work['with']['models']} with the headline")
    return "\n".join(lines)
