"""The layout of a study's out_dir, built here and nowhere else::

    <out_dir>/config.json                         the resolved config (claim_out_dir)
    <out_dir>/<env>/data/                         the env's dataset
    <out_dir>/<env>/models/<backbone>-<head>/     best.pt, last.pt, metrics.json, logs
    <out_dir>/*.csv, *.md, *.png                  the study's tables and figures

A multi-seed reproduction (``seeds=[...]``) holds one such folder per seed, ``<out_dir>/seed<k>/``, and the
tables over seeds, the figures and ``report.md`` at its top; its ``config.json`` records every result field but
the seeds, so adding a seed reuses the finished ones.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from .. import checks
from ..agents.methods import checkpoint_key
from ..errors import OutDirError
from ..locks import check_out_dir
from ..modules.model import LATER_FIELDS as LATER_MODEL_FIELDS

#: Config fields that do not change results (``headline`` only adds rows); an out_dir may be reused with other
#: values of these.
NON_RESULT_FIELDS = (
    "out_dir", "store_dir", "device", "progress", "workers", "threads", "logger", "hydra", "defaults", "headline",
)


def store(cfg) -> Path:
    """Where a study keeps its ``<env>/data`` and ``<env>/models``: ``cfg.store_dir`` when set (the jobs of a
    sweep that point at one folder share its datasets and models, each checked against its manifest or
    signature), else the out_dir."""
    return Path(cfg.store_dir or cfg.out_dir)


def env_dir(out_dir: str | Path, env: str) -> Path:
    return Path(out_dir) / env


def data_dir(out_dir: str | Path, env: str) -> Path:
    return env_dir(out_dir, env) / "data"


def model_dir(out_dir: str | Path, env: str, backbone: str, head: str, variant: str = "") -> Path:
    """``models/<backbone>-<head>``; a model with one of the authors' options (``ModelConfig.variant``, issue
    16) is another model: ``models/<backbone>-<head>-<variant>``, e.g. ``transformer-prior-first_step``."""
    return env_dir(out_dir, env) / "models" / (checkpoint_key(backbone, head) + (f"-{variant}" if variant else ""))


def best_checkpoint(out_dir: str | Path, env: str, backbone: str, head: str, variant: str = "") -> Path:
    return model_dir(out_dir, env, backbone, head, variant) / "best.pt"


def seed_dir(out_dir: str | Path, seed: int) -> Path:
    """One seed's whole reproduction inside a multi-seed out_dir."""
    return Path(out_dir) / f"seed{seed}"


def result_fields(cfg) -> dict[str, Any]:
    """The config's fields that change results, as JSON primitives (what config.json records). A multi-seed
    config records its layout instead of its seeds (each seed folder records its own seed)."""
    fields = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in NON_RESULT_FIELDS}
    if fields.get("seeds") is not None:
        fields = {k: v for k, v in fields.items() if k not in ("seed", "seeds")}
        fields["layout"] = "one folder per seed"
    return without_later_defaults(json.loads(json.dumps({k: _plain(v) for k, v in fields.items()}, default=str)))


def without_later_defaults(recorded: dict) -> dict:
    """``recorded`` (result fields, as config.json holds them) without the :data:`LATER_FIELDS` that are at their
    default; applied to both sides of a comparison, so a file written with or without them reads the same."""
    for path, default in LATER_FIELDS.items():
        *parents, name = path
        node = recorded
        for parent in parents:
            node = node.get(parent, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict) and node.get(name, default) == default:
            node.pop(name, None)
    return recorded


#: Result fields added after out_dirs were first recorded, by path: left out of config.json at their default, so
#: an out_dir made before them (which had that default implicitly) still holds this config's results.
LATER_FIELDS = {
    ("protocol",): "ours", ("compute",): True, ("losses",): ["bc"], ("adapt", "switch_schedule"): "partner",
    ("adapt", "ot_finetune"): "every_episode",
    **{("model", name): value for name, value in LATER_MODEL_FIELDS.items()},
}


def _plain(value):
    return dataclasses.asdict(value) if dataclasses.is_dataclass(value) else value


def _prepared(out_dir: Path, cfg) -> bool:
    """True when ``out_dir`` is empty or holds only what this layout puts in a study's env folders (``<env>/data``,
    ``<env>/models``) for the study's envs: datasets and models made beforehand, e.g. pretrained with torchrun,
    which the study then reuses (each checked against its own manifest or signature)."""
    envs = {preset.name for preset in getattr(cfg, "presets", [])}
    for entry in out_dir.iterdir():
        if entry.name not in envs or not entry.is_dir():
            return False
        if any(part.name not in ("data", "models") for part in entry.iterdir()):
            return False
    return True


def claim_out_dir(out_dir: str | Path, cfg) -> None:
    """Record ``cfg``'s result fields in ``out_dir/config.json``; refuse an out_dir that holds another config's
    results, naming the differing fields."""
    out_dir = check_out_dir(out_dir)
    wanted = result_fields(cfg)
    path = out_dir / "config.json"
    if path.is_file():
        try:
            stored = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise OutDirError(f"out_dir: {path} is corrupted ({err}); choose another out_dir") from None
        diff = checks.differences(without_later_defaults(stored) if isinstance(stored, dict) else stored, wanted)
        if diff:
            name, have, want = diff[0]
            fields = sorted({d[0].split(".")[0] for d in diff})
            raise OutDirError(
                f"{name}: out_dir {out_dir} holds results of another config ({have!r} there, {want!r} now; "
                f"differs in {fields}); choose another out_dir or remove it yourself"
            )
        return
    if out_dir.exists() and not _prepared(out_dir, cfg):
        raise OutDirError(f"out_dir: {out_dir} is not empty and has no config.json; choose another out_dir")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".config.json.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(wanted, indent=2, sort_keys=True))
    os.replace(tmp, path)
