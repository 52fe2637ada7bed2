"""Checkpoints: atomic writes, ``weights_only=True`` loads, and one signature that refuses the wrong model.

This is the one place that reads or writes a model file. A checkpoint is a plain dict of tensors and Python
primitives: ``signature`` (:func:`model_signature`), ``model`` (state dict), and for training state
``optimizer``, ``step``, ``best``, ``extra``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import torch

from . import checks
from .errors import ConfigError
from .modules.model import LATER_FIELDS, ModelConfig, PreferenceModel, config_from_dict, make_model
from .presets import Preset

FORMAT_VERSION = 2


class CheckpointError(ConfigError):
    """A checkpoint is missing, corrupted or belongs to another model/preset."""


def model_signature(preset: Preset, model_cfg: ModelConfig) -> dict[str, Any]:
    """What a checkpoint records so that it is only ever loaded into the same preset and architecture.

    The fields added later (:data:`~blrhac_rl.modules.model.LATER_FIELDS`) are recorded only when they differ
    from the value every earlier model had, so earlier checkpoints keep their signature and load; so is the
    preset's capacity (its locations' places, which size the model's rack input), recorded only where it is not 1.
    """
    model = dataclasses.asdict(model_cfg)
    for name, default in LATER_FIELDS.items():
        if model[name] == default:
            del model[name]
    places = {} if preset.places.single else {"capacity": list(preset.capacities)}
    return {
        "preset": preset.name,
        "num_objects": preset.num_objects,
        "num_locations": preset.num_locations,
        **places,
        "backbone": model_cfg.backbone,
        "head": model_cfg.head,
        "model": model,
    }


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
    if not isinstance(stored, dict):
        raise CheckpointError(f"checkpoint {path}: signature: expected a mapping, got {type(stored).__name__}")
    for key, want in expected.items():
        diff = checks.differences(stored.get(key), want, key)
        if diff:
            name, have, want_value = diff[0]
            raise CheckpointError(f"checkpoint {path}: {name} is {have!r}, expected {want_value!r}")


def load_model(
    path: str | Path,
    preset: Preset,
    model_cfg: ModelConfig | None = None,
    device: str | torch.device = "cpu",
    backbone: str | None = None,
    head: str | None = None,
) -> PreferenceModel:
    """A trained model from ``path`` in eval mode, refusing one made for another preset or architecture.

    With ``model_cfg`` the whole architecture must match; without it the stored config is used, and
    ``backbone``/``head`` (when given) must match.
    """
    payload = load_checkpoint(path)
    stored = payload.get("signature", {}).get("model", {})
    try:
        cfg = model_cfg or config_from_dict(stored)
    except ValueError as err:
        raise CheckpointError(f"checkpoint {path}: its model config is invalid ({err})") from None
    expected = model_signature(preset, cfg)
    expected.setdefault("capacity", None)  # a model of a preset with capacities never loads into one without
    if model_cfg is None:
        expected.pop("model")
    expected.update({k: v for k, v in (("backbone", backbone), ("head", head)) if v is not None})
    check_signature(payload, expected, path)
    model = make_model(preset, cfg)
    try:
        model.load_state_dict(payload["model"])
    except (RuntimeError, TypeError, AttributeError) as err:  # weights of another architecture than the signature says
        first = str(err).strip().splitlines()[:2]
        raise CheckpointError(f"checkpoint {path}: model weights do not fit its model config ({' '.join(first)})") from None
    return model.to(device).eval()
