"""Speed and memory figures (the targets live here, not in timed tests); ``recipes/benchmark.py`` runs them.

One module per section, each with ``run(cfg) -> dict`` (the figures, measured in the calling run so that
ratios compare numbers taken on the same machine at the same time) and ``format(result) -> str`` (the lines the
recipe prints). :data:`SECTIONS` names them in the order the recipe runs them by default; :func:`section`
imports one only when it runs, so a section whose optional extra is missing (:data:`EXTRAS`) breaks only itself.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from ..registry import Registry

#: section name -> the module that measures and formats it (imported by :func:`section`)
SECTIONS: Registry[str] = Registry("section")
for _name in ("env", "training", "adaptation", "zero_shot_wall", "scale", "assistant", "study", "load", "main_job",
              "protocol_cost", "headline_cost", "housekeep_cost"):
    SECTIONS.register(_name, f"{__name__}.{_name}")

#: sections that need an optional extra: name -> (the extra, the modules it installs)
EXTRAS = {name: ("serve", ("fastapi", "uvicorn", "httpx", "h11")) for name in ("assistant", "study")}


def section(name: str) -> ModuleType:
    """The module of section ``name`` (``run`` and ``format``), imported now."""
    return importlib.import_module(SECTIONS[name])
