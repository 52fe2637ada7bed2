"""Demonstration datasets on disk (paper Alg. 2): writer, loader and history windows.

Layout of a dataset directory::

    manifest.json                      preset, scale, seed, package versions, counts, sha256 of every file
    <split>/transitions/               memory-mapped TensorDict, batch [P, E, N] (preference, episode, step)
    <split>/preferences/               memory-mapped TensorDict, batch [P]: theta (O, L), mode_id

A transition's ``rack`` has one cell per place (S = the preset's capacities summed; S = L with capacity 1,
:class:`~blrhac_rl.presets.Places`); the vacancy mask of a window is read from it with the preset's places.

Transitions are stored preference-major, so the last K steps of one person, across its episodes, are K
consecutive rows of the flattened storage: a history window is index arithmetic, never a search. Codes are
stored in the smallest integer type that holds them (see ``MAX_OBJECTS`` in :mod:`blrhac_rl.presets`).

Datasets are shared, so loading one never runs code and never trusts it: the folder must hold exactly the
files the manifest lists with their sha256 (checked on every load, about 1 GB/s), each memmap folder exactly
the tensor fields of the format with their dtypes and shapes, tensors are opened with pickling off, and the
stored preferences must be those the manifest's preset and seed draw.
"""

from __future__ import annotations

import hashlib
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

from .. import checks, keys
from .._version import __version__
from ..errors import ConfigError
from ..population import make_population
from ..presets import SPLITS, Places, Preset, load_preset, places_of

MANIFEST = "manifest.json"
FORMAT_VERSION = 2  #: 2: the manifest lists every file with its sha256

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
#: Per-preference fields and their on-disk dtypes.
PREFERENCE_DTYPES = {keys.THETA: torch.float32, keys.MODE_ID: torch.int64}
_TD_TYPE = "<class 'tensordict._td.TensorDict'>"


#: ``manifest["source"]["kind"]`` (and ``scale``) of a dataset of recorded people (:mod:`.recorded`)
RECORDED = "sessions"


def is_recorded(manifest: dict) -> bool:
    """A dataset of recorded people: its preset is checked, not the simulated-generation fields (scale, seed,
    counts), and its people's theta is unknown (NaN), so the population is not redrawn to check it."""
    source = manifest.get("source")
    return isinstance(source, dict) and source.get("kind") == RECORDED


class DatasetError(ConfigError):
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
    shapes = {keys.RACK: (preset.num_places,), keys.REMAINING: (preset.num_objects,)}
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


def file_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under ``root`` but the manifest, by path relative to ``root`` (what the manifest lists)."""
    out = {}
    for file in sorted(root.rglob("*")):
        if file.is_file() and file.relative_to(root) != Path(MANIFEST):
            out[file.relative_to(root).as_posix()] = file_sha256(file)
    return out


def file_sha256(file: Path) -> str:
    """The sha256 of a file's bytes, read in 4 MiB blocks."""
    digest = hashlib.sha256()
    with open(file, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


def split_fields(preset: Preset, prefs: int, episodes: int) -> dict[str, dict[str, tuple[torch.dtype, tuple]]]:
    """The tensor fields (dtype, shape) of one split's ``transitions`` and ``preferences`` memmap folders."""
    o, l, n = preset.num_objects, preset.num_locations, preset.horizon
    extra = {keys.RACK: (preset.num_places,), keys.REMAINING: (o,)}
    return {
        "transitions": {k: (d, (prefs, episodes, n, *extra.get(k, ()))) for k, d in TRANSITION_DTYPES.items()},
        "preferences": {
            keys.THETA: (PREFERENCE_DTYPES[keys.THETA], (prefs, o, l)),
            keys.MODE_ID: (PREFERENCE_DTYPES[keys.MODE_ID], (prefs,)),
        },
    }


def _check_memmap_dir(td_dir: Path, fields: dict, batch: tuple, what: str) -> None:
    """Accept only the format's tensor fields: exactly these files, these dtypes and shapes, plain TensorDicts."""
    if not td_dir.is_dir():
        raise DatasetError(f"{what}: missing {td_dir}")
    meta_path = td_dir / "meta.json"
    if not meta_path.is_file():
        raise DatasetError(f"{what}: missing {meta_path}")
    try:
        meta = json.loads(meta_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"{what}: corrupted {meta_path}: {err}") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{what}: {meta_path}: expected a mapping of fields")
    entries = set(meta) - {"shape", "device", "_type"}
    if entries != set(fields):
        raise DatasetError(
            f"{what}: {meta_path}: expected exactly the fields {sorted(fields)}, got {sorted(entries)} "
            "(a dataset holds tensors only; anything else is refused)"
        )
    if meta.get("_type") != _TD_TYPE or meta.get("shape") != list(batch):
        raise DatasetError(f"{what}: {meta_path}: expected a TensorDict of batch {list(batch)}")
    for name, (dtype, shape) in fields.items():
        info = meta[name]
        want = {"dtype": str(dtype), "shape": list(shape)}
        if not isinstance(info, dict) or info.get("is_nested", False) or {k: info.get(k) for k in want} != want:
            raise DatasetError(f"{what}: {meta_path}: field {name!r} expected {want}, got {info!r}")
        file = td_dir / f"{name}.memmap"
        if not file.is_file():
            raise DatasetError(f"{what}: missing data file {file}")
        expected = torch.Size(shape).numel() * torch.empty((), dtype=dtype).element_size()
        size = file.stat().st_size
        if size != expected:
            raise DatasetError(f"{what}: {file} has {size} bytes, expected {expected} (truncated or corrupted)")


def _check_listed_files(path: Path, listed: dict) -> None:
    """The folder holds exactly the manifest's files (:func:`_check_hashes` then checks their sha256)."""
    present = {
        f.relative_to(path).as_posix() for f in path.rglob("*") if not f.is_dir() and f.relative_to(path) != Path(MANIFEST)
    }
    extra = sorted(present - set(listed))
    if extra:
        raise DatasetError(
            f"dataset {path}: unexpected file {extra[0]} (not in {MANIFEST}; a dataset holds its listed tensor files only)"
        )
    missing = sorted(set(listed) - present)
    if missing:
        raise DatasetError(f"dataset {path}: missing data file {path / missing[0]}")


def _check_hashes(path: Path, listed: dict) -> None:
    for name in sorted(listed):
        if file_sha256(path / name) != listed[name]:
            raise DatasetError(
                f"dataset {path}: {name} does not match its sha256 in {MANIFEST} (corrupted or edited)"
            )


@dataclass
class SplitData:
    """One split of a dataset: transitions [P, E, N] (memory-mapped) and the preferences behind them."""

    name: str
    transitions: TensorDict
    theta: torch.Tensor  #: (P, O, L)
    mode_id: torch.Tensor  #: (P,)
    places: Places | None = None  #: the preset's places (the rack's layout); None: one per location

    def __post_init__(self):
        if self.places is None:
            self.places = places_of((1,) * self.theta.shape[-1])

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

    def windows(self, index: torch.Tensor, history: int, cross_episode: bool = True, padding: str = "left_pad") -> TensorDict:
        """History windows ending at the flat transition ``index`` (B,); see :func:`history_windows`."""
        return history_windows(self, index, history, cross_episode, padding)


def history_windows(
    split: SplitData, index: torch.Tensor, history: int, cross_episode: bool = True, padding: str = "left_pad"
) -> TensorDict:
    """The model input for the decisions at flat transitions ``index`` (B,).

    Returns a TensorDict [B] with the current ``object`` (a_h), ``action_mask`` (vacant locations), ``rack``,
    ``remaining``, ``step_index``, the label ``correction`` (a_c), ``preference_id``, ``mode_id``,
    ``episode_id``, and ``history`` [B, K]: the last K steps of the same person, ending with the current one.
    The current step's correction is unknown and set to -1 in ``history``. With ``cross_episode=False``
    (zero-shot) the window stops at the start of the current episode; otherwise it reaches back into the
    person's earlier episodes. What fills the positions before that start is ``padding`` (:data:`PADDINGS`).
    """
    if history < 1:
        raise ValueError(f"history: expected K >= 1, got {history}")
    return gather_windows(split.flat, index, history, window_block(split, cross_episode), padding, split.places)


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


#: The rack a model is shown (``ModelConfig.rack``): ``episode`` (ours: what this episode placed where) or
#: ``first_sequence`` (the authors' generator, :func:`first_sequence_rack`); the fidelity option of issue 16.
RACKS = ("episode", "first_sequence")


def first_sequence_rack(split: SplitData) -> SplitData:
    """``split`` with the racks the authors' generator writes, in memory; the true racks become ``occupancy``,
    which the vacancy mask (``action_mask``) and nothing else reads.

    Their ``sample_sequences.py`` fills the rack of step t with ``rack[sequences[t - 1][7]] = object``:
    ``sequences`` is the split's whole table, so the location is read from its first sequence, the object from
    the current one. At step t an episode's rack therefore shows the object it placed at each step s < t where
    the split's first episode (person 0, episode 0) placed its step s: the same cells fill in the same order in
    every episode, whatever the person chose. Their generator has one cell per location, so this rack exists
    for presets of capacity 1 only (:func:`check_rack`).
    """
    if not split.places.single:
        raise ValueError(RACK_CAPACITY)
    transitions = split.transitions
    obj, true_rack = transitions[keys.OBJECT], transitions[keys.RACK]
    first = transitions[keys.CORRECTION][0, 0].long()  # (N,)
    shown = torch.zeros_like(true_rack)
    for s in range(split.horizon - 1):
        shown[:, :, s + 1 :, first[s]] = (obj[:, :, s] + 1).unsqueeze(-1).to(shown.dtype)
    fields = {k: v for k, v in transitions.items()}
    fields.update({keys.RACK: shown, keys.OCCUPANCY: true_rack.clone()})
    return SplitData(split.name, TensorDict(fields, batch_size=transitions.batch_size), split.theta, split.mode_id, split.places)


RACK_CAPACITY = (
    "rack: first_sequence (the authors' generator) writes one object per location cell, so it needs a preset of "
    "capacity 1; use rack=episode for a preset whose locations hold several objects"
)


def check_rack(rack: str, preset: Preset) -> str:
    """``rack`` (:data:`RACKS`), refused for a preset with capacities the authors' rack cannot show."""
    checks.choice(rack, "rack", RACKS)
    if rack == "first_sequence" and not preset.places.single:
        raise ValueError(f"{RACK_CAPACITY} (preset {preset.name!r} has capacities {list(preset.capacities)})")
    return rack


def shown_rack(split: SplitData, rack: str) -> SplitData:
    """``split`` as a model with ``ModelConfig.rack`` = ``rack`` sees it (itself for ours)."""
    checks.choice(rack, "rack", RACKS)
    return split if rack == "episode" else first_sequence_rack(split)


#: What fills a window's positions before the start of its block (see :func:`gather_windows`):
#: ``left_pad`` (ours): PAD steps, ``valid`` False, which embed as zeros;
#: ``first_step`` (the authors' ``get_batch`` and evaluators): copies of the block's first step, valid, its
#: correction included. At a block's first decision those copies are the current step itself, so the window
#: holds that decision's label K - 1 times; the fidelity option of issue 16, never our default.
PADDINGS = ("left_pad", "first_step")


def gather_windows(
    flat: TensorDict, index: torch.Tensor, history: int, block: int, padding: str = "left_pad", places: Places | None = None
) -> TensorDict:
    """:func:`history_windows` over flat transition rows laid out in aligned blocks of ``block`` rows; ``places``
    (the preset's, None: one per location) reads the vacancy mask off the rack.

    Shared by :func:`history_windows` and the replay-buffer storage of :mod:`blrhac_rl.data.sampler`, which
    holds the flat rows already. Every field is read with one ``index_select`` of the K window rows; the
    current step is the window's last row (always valid), so it costs no second read.
    """
    if padding not in PADDINGS:
        raise ValueError(f"padding: expected one of {list(PADDINGS)}, got {padding!r}")
    index = index.long()
    b, k = index.shape[0], history
    offsets = torch.arange(k - 1, -1, -1, device=index.device)
    pos = index.unsqueeze(1) - offsets  # (B, K), oldest first
    start = (index // block) * block
    inside = pos >= start.unsqueeze(1)
    if padding == "first_step":  # only the last row (the current step) has its correction hidden below
        pos, valid = torch.where(inside, pos, start.unsqueeze(1)), torch.ones_like(inside)
    else:
        valid = inside
        pos = torch.where(valid, pos, index.unsqueeze(1))
    pos = pos.reshape(-1)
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
    occupancy = flat.get(keys.OCCUPANCY, None)  # the true rack where the model is shown another (first_sequence_rack)
    occupied = rack if occupancy is None else occupancy.index_select(0, index)
    return TensorDict(
        {
            keys.OBJECT: current[keys.OBJECT],
            keys.ACTION_MASK: occupied == 0 if places is None else places.vacant(occupied),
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


def episode_rest(flat: TensorDict, index: torch.Tensor, horizon: int) -> TensorDict:
    """The objects and corrections of the decisions at flat ``index`` (B,) and every later decision of their
    episodes: a TensorDict [B, N] (N = ``horizon``) whose offset ``k`` is step ``step_index + k``, ``valid``
    False past the episode's last step (those rows repeat it). What the authors' theta loss scores a window's
    theta_hat against (:class:`~blrhac_rl.objectives.authors_future.AuthorsFutureLoss`)."""
    index = index.long()
    offsets = torch.arange(horizon, device=index.device)
    last = (index // horizon) * horizon + horizon - 1
    pos = index.unsqueeze(1) + offsets
    valid = pos <= last.unsqueeze(1)
    pos = torch.minimum(pos, last.unsqueeze(1)).reshape(-1)
    b = index.shape[0]
    fields = {f: flat.get(f).index_select(0, pos).view(b, horizon).long() for f in (keys.OBJECT, keys.CORRECTION)}
    return TensorDict({**fields, keys.VALID: valid}, batch_size=(b, horizon))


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


def read_manifest(path: Path) -> dict:
    """The manifest of the dataset at ``path``, refused unless it is a manifest of this format."""
    manifest_path = path / MANIFEST
    if not path.is_dir():
        raise DatasetError(f"dataset directory {path} does not exist")
    if not manifest_path.is_file():
        raise DatasetError(f"dataset {path}: missing {MANIFEST} (not a dataset, or not fully written)")
    try:
        manifest = json.loads(manifest_path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DatasetError(f"dataset {path}: corrupted {MANIFEST}: {err}") from None
    if not isinstance(manifest, dict):
        raise DatasetError(f"dataset {path}: corrupted {MANIFEST}: expected a mapping")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"format_version: dataset {path} has format {version!r}, expected {FORMAT_VERSION} "
            "(made by another blrhac-rl version; generate it again)"
        )
    for key, kind in (("preset", dict), ("counts", dict), ("files", dict), ("seed", int), ("scale", str)):
        if not isinstance(manifest.get(key), kind) or isinstance(manifest.get(key), bool):
            raise DatasetError(f"dataset {path}: corrupted {MANIFEST}: {key}: expected a {kind.__name__}")
    return manifest


def check_manifest(manifest: dict, path: Path, expected: dict, existing: bool = False) -> None:
    """Refuse a manifest whose fields differ from ``expected`` (preset, scale, seed, counts), naming the first;
    ``existing``: the dataset is in the way of a new one (generation), not one being opened. A recorded
    dataset is checked for its preset only (:func:`is_recorded`)."""
    if is_recorded(manifest):
        expected = {key: want for key, want in expected.items() if key == "preset"}
    for key, want in expected.items():
        diff = checks.differences(manifest.get(key), want, key)
        if diff:
            name, have, want_value = diff[0]
            if existing:
                raise DatasetError(
                    f"{name}: {path} already holds a dataset made with {have!r}, expected {want_value!r}; "
                    "choose another directory or remove it yourself"
                )
            raise DatasetError(f"{name}: dataset {path} was made with {have!r}, expected {want_value!r}")


def load_dataset(
    path: str | Path, preset: str | Preset | None = None, splits=SPLITS, expected: dict | None = None
) -> Dataset:
    """Open the dataset at ``path`` after checking every file (see the module doc).

    With ``preset`` given, refuse a dataset made for another preset; ``expected`` maps manifest fields (``scale``,
    ``seed``, ``counts``, ...) to the values the caller's config implies, each mismatch named by field.
    """
    path = Path(path)
    manifest = read_manifest(path)
    try:
        stored = load_preset(manifest["preset"])
    except ConfigError as err:
        raise DatasetError(f"dataset {path}: {MANIFEST}: {err}") from None
    wanted = dict(expected or {})
    if preset is not None:
        wanted = {"preset": json.loads(json.dumps(load_preset(preset).to_dict())), **wanted}
    check_manifest(manifest, path, wanted)
    _check_listed_files(path, manifest["files"])
    population = None
    out = {}
    for split in splits:
        counts = manifest["counts"].get(split)
        if not isinstance(counts, dict):
            raise DatasetError(f"dataset {path}: manifest has no split {split!r}")
        try:
            prefs = checks.positive_int(counts["preferences"], "preferences")
            episodes = checks.positive_int(counts["episodes"], "episodes")
        except (KeyError, ConfigError) as err:
            raise DatasetError(f"dataset {path}: corrupted {MANIFEST}: counts.{split}: {err}") from None
        fields = split_fields(stored, prefs, episodes)
        what = f"dataset {path}, split {split!r}"
        t_dir, p_dir = path / split / "transitions", path / split / "preferences"
        _check_memmap_dir(t_dir, fields["transitions"], (prefs, episodes, stored.horizon), what)
        _check_memmap_dir(p_dir, fields["preferences"], (prefs,), what)
        _check_hashes(path, {k: v for k, v in manifest["files"].items() if k.startswith(f"{split}/")})
        transitions = TensorDict.load_memmap(t_dir, allow_pickle=False)
        prefs_td = TensorDict.load_memmap(p_dir, allow_pickle=False)
        if is_recorded(manifest):
            out[split] = SplitData(split, transitions, prefs_td.get(keys.THETA), prefs_td.get(keys.MODE_ID), stored.places)
            continue
        population = population or make_population(stored, manifest["seed"])
        people = population[split]
        if prefs > len(people) or not (
            torch.equal(prefs_td.get(keys.THETA), people.theta[:prefs])
            and torch.equal(prefs_td.get(keys.MODE_ID), people.mode_id[:prefs])
        ):
            raise DatasetError(
                f"seed: dataset {path}, split {split!r}: the stored preferences are not those of the manifest's "
                f"preset and seed {manifest['seed']} (manifest edited, or data of another dataset)"
            )
        out[split] = SplitData(split, transitions, prefs_td.get(keys.THETA), prefs_td.get(keys.MODE_ID), stored.places)
    return Dataset(path, manifest, stored, out)
