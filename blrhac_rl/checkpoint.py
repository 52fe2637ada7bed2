"""Checkpoints: atomic writes, ``weights_only=True`` loads, and a signature that refuses the wrong model.

A checkpoint is a plain dict of tensors and Python primitives: ``signature`` (preset dims, backbone, head,
model config), ``model`` (state dict), and for training state ``optimizer``, ``step``, ``best``, ``extra``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupted or belongs to another model/preset."""


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save({"format_version": FORMAT_VERSION, **payload}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, expected_signature: dict[str, Any] | None = None) -> dict[str, Any]:
    """Load with ``weights_only=True``; with ``expected_signature`` given, refuse any mismatch by field."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated zip, pickle garbage, unsupported global...
        raise CheckpointError(f"checkpoint {path} is corrupted or truncated ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION or "model" not in payload:
        raise CheckpointError(f"checkpoint {path} is not a blrhac-rl checkpoint (format {FORMAT_VERSION})")
    if expected_signature is not None:
        check_signature(payload, expected_signature, path)
    return payload


def check_signature(payload: dict[str, Any], expected: dict[str, Any], path: str | Path) -> None:
    """Refuse a loaded checkpoint whose signature differs from ``expected`` in any field (named in the error)."""
    stored = payload.get("signature", {})
    for key, want in expected.items():
        have = stored.get(key)
        if have != want:
            raise CheckpointError(f"checkpoint {path}: {key} is {have!r}, expected {want!r}")
