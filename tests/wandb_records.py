"""What an offline wandb run recorded, read back from its ``run-*.wandb`` file as a dashboard would get it after
``wandb sync``: the run (name, group, job type), its config, and every history row.

wandb 0.32 ships no Python reader of its datastore (``wandb.sdk.internal.datastore`` is gone, the writer is its
Go core), so this reads the format itself: the LevelDB log format (32 KiB blocks of chunks, each with a 7-byte
header: crc, length, type) after wandb's 7-byte file header, each record one of wandb's own protobuf
``Record`` messages (``wandb.proto.wandb_internal_pb2``), parsed by wandb's classes.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any, Iterator

BLOCK, HEADER, FILE_HEADER = 32768, 7, 7
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def records(run_dir: Path) -> Iterator[Any]:
    """Every ``Record`` of the run in ``run_dir`` (an ``offline-run-*`` folder), in the order written."""
    from wandb.proto import wandb_internal_pb2

    (path,) = Path(run_dir).glob("run-*.wandb")
    data, pos, record = path.read_bytes(), FILE_HEADER, b""
    while pos + HEADER <= len(data):
        if BLOCK - pos % BLOCK < HEADER:  # a block's tail too short for a header is padding
            pos += BLOCK - pos % BLOCK
            continue
        _, length, kind = struct.unpack("<IHB", data[pos : pos + HEADER])
        record += data[pos + HEADER : pos + HEADER + length]
        pos += HEADER + length
        if kind in (FULL, LAST):
            parsed = wandb_internal_pb2.Record()
            parsed.ParseFromString(record)
            yield parsed
            record = b""


def _key(item) -> str:
    return "/".join(item.nested_key) if item.nested_key else item.key


def run_record(run_dir: Path):
    """The run's ``RunRecord`` (``display_name``, ``run_group``, ``job_type``, ``config``)."""
    for record in records(run_dir):
        if record.WhichOneof("record_type") == "run":
            return record.run
    raise AssertionError(f"no run record in {run_dir}")


def config(run_dir: Path) -> dict[str, Any]:
    """The run's config as a dashboard shows it: the run record's, then every later config update."""
    out: dict[str, Any] = {}
    for record in records(run_dir):
        kind = record.WhichOneof("record_type")
        update = record.run.config.update if kind == "run" else record.config.update if kind == "config" else []
        for item in update:
            out[_key(item)] = json.loads(item.value_json)
    out.pop("_wandb", None)
    return out


def history(run_dir: Path) -> list[dict[str, Any]]:
    """Every history row the run logged (``wandb.log``): key -> value."""
    rows = []
    for record in records(run_dir):
        if record.WhichOneof("record_type") == "history":
            rows.append({_key(item): json.loads(item.value_json) for item in record.history.item})
    return rows


def offline_runs(folder: Path) -> list[Path]:
    """The offline runs under ``folder``'s ``wandb/`` (what ``wandb sync <folder>/wandb/offline-run-*`` uploads)."""
    return sorted(Path(folder).glob("wandb/offline-run-*"))
