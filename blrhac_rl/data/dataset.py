"""Demonstration datasets on disk (paper Alg. 2): writer, loader and history windows.

Layout of a dataset directory::

    manifest.json                      preset, scale, seed, package versions, counts, files
    <split>/transitions/               memory-mapped TensorDict, batch [P, E, N] (preference, episode, step)
    <split>/preferences/               memory-mapped TensorDict, batch [P]: theta (O, L), mode_id

Transitions are stored preference-major, so the last K steps of one person, across its episodes, are K
consecutive rows of the flattened storage: a history window is index arithmetic, never a search. Codes are
stored in the smallest integer type that holds them (see ``MAX_OBJECTS`` in :mod:`blrhac_rl.presets`).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy
import tensordict
import torch
import torchrl
from tensordict import TensorDict

from .. import keys
from .._version import __version__
from ..presets import SPLITS, Preset, load_preset

MANIFEST = "manifest.json"
FORMAT_VERSION = 1

#: Per-transition fields and their on-disk dtypes (codes < 256 by the preset limits).
TRANSITION_DTYPES = {
    keys.OBJECT: torch.uint8,
    keys.ACTION: torch.uint8,
    keys.CORRECTION: torch.uint8,
    keys.RACK: torch.uint8,
    keys.REMAINING: torch.uint8,
    keys.STEP_INDEX: torch.uint8,
    keys.REWARD: torch.uint8,
    keys.PREFERENCE_ID: torch.int32,
    keys.MODE_ID: torch.uint8,
    keys.EPISODE_ID: torch.int32,
}


class DatasetError(ValueError):
    """A dataset directory is missing, incomplete, corrupted or made for another config."""


def package_versions() -> dict[str, str]:
    return {
        "blrhac_rl": __version__,
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "tensordict": tensordict.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": numpy.__version__,
    }


def empty_split(preset: Preset, num_preferences: int, num_episodes: int, path: Path) -> TensorDict:
    """A zero-filled memory-mapped transitions TensorDict [P, E, N] at ``path``."""
    p, e, n = num_preferences, num_episodes, preset.horizon
    o, l = preset.num_objects, preset.num_locations
    shapes = {keys.RACK: (l,), keys.REMAINING: (o,)}
    fields = {
        key: torch.empty((p, e, n, *shapes.get(key, ())), dtype=dtype, device="meta")
        for key, dtype in TRANSITION_DTYPES.items()
    }
    return TensorDict(fields, batch_size=[p, e, n], device="meta").memmap_like(str(path), existsok=False)


def write_manifest(path: Path, manifest: dict) -> None:
    tmp = path / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=2, sort_keys=True))
    os.replace(tmp, path / MANIFEST)


def finalize(tmp_dir: Path, out_dir: Path) -> None:
    """Atomically move a fully written dataset from ``tmp_dir`` to ``out_dir``."""
    os.replace(tmp_dir, out_dir)


def temp_dir_for(out_dir: Path) -> Path:
    """A fresh sibling of ``out_dir`` to write into, so the final rename stays on one filesystem."""
    tmp = out_dir.parent / f".{out_dir.name}.tmp-{os.getpid()}-{time.monotonic_ns()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    return tmp


def _check_files(td_dir: Path, what: str) -> None:
    """Fail clearly when a memmap directory is missing or a file is shorter than its declared shape."""
    meta_path = td_dir / "meta.json"
    if not meta_path.is_file():
        raise DatasetError(f"{what}: missing {meta_path}")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{what}: corrupted {meta_path}: {err}") from None
    for name, info in meta.items():
        if not isinstance(info, dict) or "dtype" not in info:
            continue
        file = td_dir / f"{name}.memmap"
        dtype = getattr(torch, info["dtype"].removeprefix("torch."))
        numel = 1
        for s in info["shape"]:
            numel *= s
        expected = numel * torch.empty((), dtype=dtype).element_size()
        if not file.is_file():
            raise DatasetError(f"{what}: missing data file {file}")
        size = file.stat().st_size
        if size != expected:
            raise DatasetError(f"{what}: {file} has {size} bytes, expected {expected} (truncated or corrupted)")


@dataclass
class SplitData:
    """One split of a dataset: transitions [P, E, N] (memory-mapped) and the preferences behind them."""

    name: str
    transitions: TensorDict
    theta: torch.Tensor  #: (P, O, L)
    mode_id: torch.Tensor  #: (P,)

    @property
    def num_preferences(self) -> int:
        return self.transitions.batch_size[0]

    @property
    def num_episodes(self) -> int:
        return self.transitions.batch_size[1]

    @property
    def horizon(self) -> int:
        return self.transitions.batch_size[2]

    def __len__(self) -> int:
        return self.transitions.numel()

    @property
    def flat(self) -> TensorDict:
        """The transitions as one flat storage of P * E * N rows (a view, nothing is read)."""
        return self.transitions.reshape(-1)

    def flat_index(self, preference: torch.Tensor, episode: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        return (preference * self.num_episodes + episode) * self.horizon + step

    def windows(self, index: torch.Tensor, history: int, cross_episode: bool = True) -> TensorDict:
        """History windows ending at the flat transition ``index`` (B,); see :func:`history_windows`."""
        return history_windows(self, index, history, cross_episode)


def history_windows(split: SplitData, index: torch.Tensor, history: int, cross_episode: bool = True) -> TensorDict:
    """The model input for the decisions at flat transitions ``index`` (B,).

    Returns a TensorDict [B] with the current ``object`` (a_h), ``action_mask`` (vacant locations), ``rack``,
    ``remaining``, ``step_index``, the label ``correction`` (a_c), ``preference_id``, ``mode_id``,
    ``episode_id``, and ``history`` [B, K]: the last K steps of the same person, ending with the current one,
    left-padded (``valid`` False on padding). The current step's correction is unknown and set to -1 in
    ``history``. With ``cross_episode=False`` (zero-shot) the window stops at the start of the current episode;
    otherwise it reaches back into the person's earlier episodes.
    """
    if history < 1:
        raise ValueError(f"history: expected K >= 1, got {history}")
    return gather_windows(split.flat, index, history, window_block(split, cross_episode))


def window_block(split: SplitData, cross_episode: bool) -> int:
    """Rows a window may reach back over: one person's episodes (cross-episode) or one episode (zero-shot).

    Blocks are aligned in the flat storage (preference-major layout): a window starts at ``index // block * block``.
    """
    return split.horizon * split.num_episodes if cross_episode else split.horizon


#: The transition fields :func:`gather_windows` reads (``action`` and ``reward`` are never part of a window).
WINDOW_FIELDS = (
    keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.STEP_INDEX, keys.PREFERENCE_ID, keys.MODE_ID,
    keys.EPISODE_ID,
)
_HISTORY_FIELDS = (keys.OBJECT, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.STEP_INDEX, keys.EPISODE_ID)


def gather_windows(flat: TensorDict, index: torch.Tensor, history: int, block: int) -> TensorDict:
    """:func:`history_windows` over flat transition rows laid out in aligned blocks of ``block`` rows.

    Shared by :func:`history_windows` and the replay-buffer storage of :mod:`blrhac_rl.data.sampler`, which
    holds the flat rows already. Every field is read with one ``index_select`` of the K window rows; the
    current step is the window's last row (always valid), so it costs no second read.
    """
    index = index.long()
    b, k = index.shape[0], history
    offsets = torch.arange(k - 1, -1, -1, device=index.device)
    pos = index.unsqueeze(1) - offsets  # (B, K), oldest first
    start = (index // block) * block
    valid = pos >= start.unsqueeze(1)
    pos = torch.where(valid, pos, index.unsqueeze(1)).reshape(-1)
    rows = {}
    for f in _HISTORY_FIELDS:
        src = flat.get(f)
        rows[f] = src.index_select(0, pos).view(b, k, *src.shape[1:])
    current = {f: rows[f][:, -1].to(torch.long, copy=True) for f in _HISTORY_FIELDS}
    for f in (keys.PREFERENCE_ID, keys.MODE_ID):
        current[f] = flat.get(f).index_select(0, index).to(torch.long, copy=True)
    for f in (keys.RACK, keys.REMAINING):  # padding 0: a product with the mask, far cheaper than a broadcast fill
        rows[f] = rows[f] * valid.unsqueeze(-1)
    hist = {f: rows[f].long() for f in _HISTORY_FIELDS}
    invalid = ~valid
    correction = hist[keys.CORRECTION]
    correction[:, -1] = -1
    correction.masked_fill_(invalid, -1)
    hist[keys.OBJECT].masked_fill_(invalid, -1)
    hist[keys.VALID] = valid
    rack = current[keys.RACK]
    return TensorDict(
        {
            keys.OBJECT: current[keys.OBJECT],
            keys.ACTION_MASK: rack == 0,
            keys.RACK: rack,
            keys.REMAINING: current[keys.REMAINING],
            keys.STEP_INDEX: current[keys.STEP_INDEX],
            keys.CORRECTION: current[keys.CORRECTION],
            keys.PREFERENCE_ID: current[keys.PREFERENCE_ID],
            keys.MODE_ID: current[keys.MODE_ID],
            keys.EPISODE_ID: current[keys.EPISODE_ID],
            keys.HISTORY: TensorDict(hist, batch_size=(b, k)),
        },
        batch_size=(b,),
    )


@dataclass
class Dataset:
    """A demonstration dataset opened from disk without reading it into memory."""

    path: Path
    manifest: dict
    preset: Preset
    splits: dict[str, SplitData]

    def __getitem__(self, split: str) -> SplitData:
        if split not in self.splits:
            raise DatasetError(
                f"split: dataset {self.path} has splits {sorted(self.splits)}, not {split!r}"
            )
        return self.splits[split]


def load_dataset(path: str | Path, preset: str | Preset | None = None, splits=SPLITS) -> Dataset:
    """Open the dataset at ``path``; with ``preset`` given, refuse a dataset made for another preset."""
    path = Path(path)
    manifest_path = path / MANIFEST
    if not path.is_dir():
        raise DatasetError(f"dataset directory {path} does not exist")
    if not manifest_path.is_file():
        raise DatasetError(f"dataset {path}: missing {MANIFEST} (not a dataset, or not fully written)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"dataset {path}: corrupted {MANIFEST}: {err}") from None
    stored = load_preset(manifest["preset"])
    if preset is not None:
        wanted = load_preset(preset)
        if wanted != stored:
            raise DatasetError(
                f"dataset {path} was made for preset {stored.name!r} "
                f"({stored.num_objects} objects x {stored.num_locations} locations), "
                f"not for the requested preset {wanted.name!r} "
                f"({wanted.num_objects} x {wanted.num_locations})"
            )
    out = {}
    for split in splits:
        if split not in manifest["counts"]:
            raise DatasetError(f"dataset {path}: manifest has no split {split!r}")
        counts = manifest["counts"][split]
        t_dir, p_dir = path / split / "transitions", path / split / "preferences"
        _check_files(t_dir, f"dataset {path}, split {split!r}")
        _check_files(p_dir, f"dataset {path}, split {split!r}")
        transitions = TensorDict.load_memmap(t_dir)
        prefs = TensorDict.load_memmap(p_dir)
        expected = (counts["preferences"], counts["episodes"], stored.horizon)
        if tuple(transitions.batch_size) != expected:
            raise DatasetError(
                f"dataset {path}, split {split!r}: transitions have shape {tuple(transitions.batch_size)}, "
                f"manifest says {expected}"
            )
        out[split] = SplitData(split, transitions, prefs.get(keys.THETA), prefs.get(keys.MODE_ID))
    return Dataset(path, manifest, stored, out)
