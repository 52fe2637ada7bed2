"""Wall time of the zero-shot study (``recipes/zero_shot.py``, paper Table 1) from scratch, in a fresh process."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .common import recipe_command, timed_run


def zero_shot_wall_time(env: str = "small", seed: int = 0, extra: tuple[str, ...] = ()) -> dict:
    """Wall time of ``recipes/zero_shot.py env=<env> scale=quick`` from scratch, in a fresh process (``extra``:
    more overrides), and the models it trained."""
    with tempfile.TemporaryDirectory() as tmp:
        wall = timed_run(recipe_command(
            "zero_shot", f"env={env}", "scale=quick", f"seed={seed}", f"out_dir={tmp}/zs", "progress=false",
            "logger.backends=[csv]", *extra,
        ))
        models = len(list(Path(tmp).glob(f"zs/{env}/models/*/best.pt")))
        return {"env": env, "wall_s": wall, "models": models}


def run(cfg) -> dict:
    return zero_shot_wall_time("small", extra=tuple(cfg.zero_shot_overrides))


def format(result: dict) -> str:
    return (f"recipes/zero_shot.py env={result['env']} scale=quick from scratch: {result['wall_s']:.0f} s "
            f"({result['models']} models)")
