"""Recorded sessions are data: the server's database as a dataset ``pretrain.py data_dir=DIR`` trains on."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from ..data.recorded import RecordedEpisode, write_recorded_dataset
from ..presets import preset_from_dict
from .config import ExportConfig
from .store import Store, StoreError


def recorded_episodes(store: Store, condition: str | None = None) -> Iterator[RecordedEpisode]:
    """Every finished episode of the database (of ``condition`` alone when given), each session's in order; the
    person is the study participant the session belongs to (all their sessions are one human), else the
    session itself. Practice sessions are left out, and withdrawn participants are no longer there."""
    for sid, participant, _, _, steps in store.finished_episodes(condition):
        codes = np.asarray(steps, dtype=np.int64).reshape(-1, 3)
        yield RecordedEpisode(participant or sid, codes[:, 0], codes[:, 1], codes[:, 2], session=sid)


def export_sessions(config: ExportConfig) -> dict[str, Any]:
    """Write ``config.db``'s finished episodes as a dataset at ``config.out_dir``; returns its manifest."""
    store = Store.read_only(config.db)
    try:
        meta = store.meta()
        if "preset" not in meta:
            raise StoreError(f"db: {config.db} records no sessions (no preset in its meta table)")
        preset = preset_from_dict(meta["preset"], source=f"db {config.db}")
        conditions = meta.get("conditions", [meta.get("method")])
        if config.condition is not None and config.condition not in conditions:
            raise StoreError(f"condition: {config.db} has no condition {config.condition!r}; expected one of {conditions}")
        source = {"db": str(Path(config.db).absolute()), "method": meta.get("method"), "study": meta.get("study"),
                  "condition": config.condition, "exported": time.time()}
        return write_recorded_dataset(
            preset, recorded_episodes(store, config.condition), config.out_dir, source, config.episodes_per_person, config.eval_share,
            config.seed, config.mix_dir, config.mix_weight,
        )
    finally:
        store.close()
