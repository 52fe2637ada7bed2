"""Datasets of recorded people (the live assistant's sessions), in exactly the format :mod:`.generate` writes.

Real people have no known preference and play different numbers of episodes, so the [P, E, N] layout is
filled with *blocks*: E consecutive finished episodes of one session per block (a block is one row of P, so
history windows reach back across the episodes of the block, as they do across a simulated person's; never
across two sessions, which were separate runs of an agent). A person is a human: a study's participant with
every session they played (one per condition, within subjects), or a session of its own. People, never
sessions or blocks, are assigned to splits (all of a person's blocks land in one split, so no human is in both
train and eval): ``eval`` gets ``eval_share`` of them (at least one), ``train`` the rest; ``test`` and ``test_far`` hold the eval people again
(the format has them; there is no far mode among real people). theta is unknown: stored as NaN, mode_id 0.

The manifest's ``source`` names where the data came from (``{"kind": "sessions", ...}``); loaders then check the
preset but not the simulated-generation fields (scale, seed, counts), and do not redraw the population.

Mixing with simulated data: the train split also takes blocks cut the same way from a generated dataset's train
split (its people's consecutive episodes), as many as make ``mix_weight`` of the train split's transitions
simulated (recorded blocks are repeated when the simulated data are too few for the weight asked).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import torch
from tensordict import TensorDict

from .. import keys
from ..locks import check_out_dir, clean_stale_temps, hold_out_dir
from ..presets import SPLITS, Preset
from ..seeding import generator
from .dataset import (
    FORMAT_VERSION,
    RECORDED,
    DatasetError,
    empty_split,
    file_hashes,
    finalize,
    load_dataset,
    package_versions,
    temp_dir_for,
    write_manifest,
)



@dataclass(frozen=True)
class RecordedEpisode:
    """One finished episode of one person: the objects in the order they were placed, the agent's proposals
    and where the person put each (all (N,) location / object codes); ``session``: the session it was played
    in (blocks never span two), the person's own name when None."""

    person: str
    objects: np.ndarray
    proposals: np.ndarray
    corrections: np.ndarray
    session: str | None = None


def _episode_arrays(preset: Preset, episodes: Sequence[RecordedEpisode]) -> dict[str, np.ndarray]:
    """The per-step fields of ``episodes`` (D, N, ...) in the format's dtypes; rack and remaining are rebuilt
    from the placements (what the env would have shown before each step: each object in the next free place of
    its location)."""
    d, n, o, l = len(episodes), preset.horizon, preset.num_objects, preset.num_locations
    obj = np.stack([e.objects for e in episodes]).astype(np.int64)
    proposal = np.stack([e.proposals for e in episodes]).astype(np.int64)
    correction = np.stack([e.corrections for e in episodes]).astype(np.int64)
    rows = np.arange(d)
    first_cell = preset.places.offset.numpy()
    used = np.zeros((d, l), dtype=np.int64)  # places taken so far at each location
    rack = np.zeros((d, n, preset.num_places), dtype=np.uint8)
    remaining = np.zeros((d, n, o), dtype=np.int64)
    np.add.at(remaining[:, 0], (np.repeat(rows, n), obj.reshape(-1)), 1)
    for t in range(1, n):
        rack[:, t] = rack[:, t - 1]
        loc = correction[:, t - 1]
        rack[rows, t, first_cell[loc] + used[rows, loc]] = obj[:, t - 1] + 1
        used[rows, loc] += 1
        remaining[:, t] = remaining[:, t - 1]
        remaining[rows, t, obj[:, t - 1]] -= 1
    return {
        keys.OBJECT: obj.astype(np.uint8),
        keys.ACTION: proposal.astype(np.uint8),
        keys.CORRECTION: correction.astype(np.uint8),
        keys.RACK: rack,
        keys.REMAINING: remaining.astype(np.uint8),
        keys.STEP_INDEX: np.broadcast_to(np.arange(n, dtype=np.uint8), (d, n)).copy(),
        keys.REWARD: (proposal == correction).astype(np.uint8),
    }


def _check_episodes(preset: Preset, episodes: Sequence[RecordedEpisode]) -> None:
    """Every episode has N steps of valid codes, and no location takes more objects than its capacity."""
    n, o, l = preset.horizon, preset.num_objects, preset.num_locations
    capacity = np.array(preset.capacities)
    for e in episodes:
        if not (len(e.objects) == len(e.proposals) == len(e.corrections) == n):
            raise DatasetError(f"episodes: person {e.person} has an episode of {len(e.objects)} steps, expected {n}")
        if e.objects.min() < 0 or e.objects.max() >= o or min(e.proposals.min(), e.corrections.min()) < 0 or max(
            e.proposals.max(), e.corrections.max()
        ) >= l or (np.bincount(e.corrections, minlength=l) > capacity).any():
            raise DatasetError(f"episodes: person {e.person} has an episode that is not a valid placement sequence")


def _blocks(episodes: Sequence[RecordedEpisode], per_block: int) -> dict[str, list[list[int]]]:
    """Per person (in first-seen order): blocks of ``per_block`` consecutive episode indices of one of their
    sessions; each session's leftovers dropped."""
    by_session: dict[tuple[str, str], list[int]] = {}
    for i, e in enumerate(episodes):
        by_session.setdefault((e.person, e.session or e.person), []).append(i)
    out: dict[str, list[list[int]]] = {}
    for (person, _), idx in by_session.items():
        out.setdefault(person, []).extend(idx[b : b + per_block] for b in range(0, len(idx) - per_block + 1, per_block))
    return out


def _sessions(episodes: Sequence[RecordedEpisode], people_blocks: list[list[list[int]]]) -> int:
    """How many sessions the blocks of these people come from."""
    return len({episodes[i].session or episodes[i].person for blocks in people_blocks for block in blocks for i in block})


def write_recorded_dataset(
    preset: Preset,
    episodes: Iterable[RecordedEpisode],
    out_dir: str | Path,
    source: dict[str, Any],
    episodes_per_person: int = 1,
    eval_share: float = 0.2,
    seed: int = 0,
    mix_dir: str | Path | None = None,
    mix_weight: float = 0.0,
) -> dict[str, Any]:
    """Write the recorded ``episodes`` (one person's in order) as a dataset at ``out_dir``; returns its manifest.

    ``out_dir`` must not exist yet or be empty (existing data are never replaced); it is written into a
    temporary sibling renamed into place at the end, holding ``out_dir``'s lock.
    """
    episodes = list(episodes)
    _check_episodes(preset, episodes)
    blocks = _blocks(episodes, episodes_per_person)
    people = [p for p, b in blocks.items() if b]
    if len(people) < 2:
        raise DatasetError(
            f"db: expected at least 2 people with {episodes_per_person} finished episode(s) each "
            f"(one for train, one for eval), got {len(people)}"
        )
    order = torch.randperm(len(people), generator=generator(seed, "export", "splits")).tolist()
    n_eval = min(len(people) - 1, max(1, round(eval_share * len(people))))
    assigned = {"eval": [people[i] for i in order[:n_eval]], "train": [people[i] for i in order[n_eval:]]}
    out_dir = check_out_dir(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise DatasetError(f"out_dir: {out_dir} already holds something; choose another out_dir (nothing is overwritten)")
    arrays = _episode_arrays(preset, episodes)
    train_rows = [idx for p in assigned["train"] for idx in blocks[p]]
    eval_rows = [idx for p in assigned["eval"] for idx in blocks[p]]
    simulated, achieved, repeat = None, 0.0, 1
    if mix_dir is not None:
        simulated, repeat = _simulated_blocks(preset, mix_dir, episodes_per_person, len(train_rows), mix_weight, seed)
        sim_blocks = simulated[keys.OBJECT].shape[0]
        achieved = sim_blocks / (sim_blocks + repeat * len(train_rows))
    splits = {
        "train": _assemble(arrays, train_rows * repeat, simulated),
        "eval": _assemble(arrays, eval_rows, None),
    }
    splits["test"] = splits["test_far"] = splits["eval"]
    counts = {
        split: {"preferences": int(fields[keys.OBJECT].shape[0]), "episodes": episodes_per_person,
                "transitions": int(fields[keys.OBJECT].size)}
        for split, fields in splits.items()
    }
    manifest = {
        "format_version": FORMAT_VERSION,
        "preset": json.loads(json.dumps(preset.to_dict())),
        "scale": RECORDED,
        "seed": seed,
        "counts": counts,
        "versions": package_versions(),
        "source": {
            **source, "kind": RECORDED, "people": {s: len(v) for s, v in assigned.items()},
            "sessions": {s: _sessions(episodes, [blocks[p] for p in v]) for s, v in assigned.items()},
            "people_are": "humans: a study's participant with all their sessions, or a session of its own",
            "episodes": len(episodes), "episodes_used": (len(train_rows) + len(eval_rows)) * episodes_per_person,
            "test_splits": "the eval people", "theta": "unknown (NaN)",
            "mix": None if mix_dir is None else {
                "dir": str(mix_dir), "weight": mix_weight, "achieved_weight": achieved, "recorded_repeats": repeat,
            },
        },
    }
    with hold_out_dir(out_dir):
        clean_stale_temps(out_dir)
        tmp = temp_dir_for(out_dir)
        try:
            for split in SPLITS:
                _write_split(preset, splits[split], episodes_per_person, tmp / split)
            manifest["files"] = file_hashes(tmp)
            write_manifest(tmp, manifest)
            if out_dir.exists():
                out_dir.rmdir()
            finalize(tmp, out_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return manifest


def _assemble(arrays, block_rows: list[list[int]], simulated: dict | None) -> dict[str, np.ndarray]:
    """Fields [P, E, N, ...] of the blocks (each a list of E episode indices), then the simulated blocks."""
    index = np.asarray(block_rows, dtype=np.int64)
    out = {key: value[index] for key, value in arrays.items()}
    if simulated is not None:
        out = {key: np.concatenate([out[key], simulated[key]]) for key in out}
    return out


def _simulated_blocks(preset, mix_dir, per_block: int, recorded_blocks: int, weight: float, seed: int):
    """Blocks of ``per_block`` consecutive episodes from a generated dataset's train split, as many as make
    ``weight`` of the train transitions simulated; with too few, the recorded blocks are repeated instead."""
    dataset = load_dataset(mix_dir, preset=preset, splits=("train",))
    split = dataset["train"]
    p, e = split.num_preferences, split.num_episodes
    if e < per_block:
        raise DatasetError(f"mix_dir: its people have {e} episodes, fewer than episodes_per_person={per_block}")
    usable = e // per_block * per_block
    fields = {key: split.transitions.get(key)[:, :usable].numpy() for key in
              (keys.OBJECT, keys.ACTION, keys.CORRECTION, keys.RACK, keys.REMAINING, keys.STEP_INDEX, keys.REWARD)}
    fields = {key: v.reshape(p * (usable // per_block), per_block, *v.shape[2:]) for key, v in fields.items()}
    available = fields[keys.OBJECT].shape[0]
    wanted = weight / (1 - weight) * recorded_blocks
    repeat = 1
    if wanted > available:
        repeat = max(1, round(available * (1 - weight) / (weight * recorded_blocks)))
        take = available
    else:
        take = max(1, round(wanted))
    chosen = torch.randperm(available, generator=generator(seed, "export", "mix"))[:take].sort().values.numpy()
    return {key: v[chosen] for key, v in fields.items()}, repeat


def _write_split(preset: Preset, fields: dict[str, np.ndarray], episodes: int, path: Path) -> None:
    p = fields[keys.OBJECT].shape[0]
    store = empty_split(preset, p, episodes, path / "transitions")
    for key, value in fields.items():
        store.get(key).copy_(torch.from_numpy(np.ascontiguousarray(value)))
    ids = torch.arange(p, dtype=torch.int32).view(p, 1, 1).expand(p, episodes, preset.horizon)
    store.get(keys.PREFERENCE_ID).copy_(ids)
    store.get(keys.EPISODE_ID).copy_(torch.arange(episodes, dtype=torch.int32).view(1, episodes, 1).expand_as(ids))
    store.get(keys.MODE_ID).zero_()
    TensorDict(
        {
            keys.THETA: torch.full((p, preset.num_objects, preset.num_locations), float("nan"), dtype=torch.float32),
            keys.MODE_ID: torch.zeros(p, dtype=torch.int64),
        },
        batch_size=[p],
    ).memmap(str(path / "preferences"))

