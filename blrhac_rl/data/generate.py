"""Collect demonstration datasets by letting the simulated person act as the expert through the TorchRL env.

Each split is run in batches of up to ``chunk_size`` parallel episodes, and every batch's block is written
straight into the memory-mapped storage, so memory stays bounded by one batch whatever the scale.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict

from .. import checks, keys
from ..envs.runner import run_episode
from ..envs.torchrl_env import ExpertPolicy, SurfaceRearrangementEnv
from ..population import make_population
from ..locks import check_out_dir, clean_stale_temps, hold_out_dir
from ..progress import progress_bar
from ..presets import SPLITS, Preset, PresetError, load_preset
from ..seeding import derive_seed
from .dataset import (
    FORMAT_VERSION,
    MANIFEST,
    TRANSITION_DTYPES,
    DatasetError,
    check_manifest,
    empty_split,
    file_hashes,
    finalize,
    load_dataset,
    package_versions,
    read_manifest,
    temp_dir_for,
    write_manifest,
)


@dataclass(frozen=True)
class SplitScale:
    """How much of one split to collect."""

    preferences: int | None = None  #: people of the split to use (None = all of the preset's split)
    episodes: int = 20  #: episodes per person


@dataclass(frozen=True)
class DatasetScale:
    """Dataset sizes per split (paper: train 1000 people x 1000 episodes, others 100 x 20)."""

    name: str = "quick"
    train: SplitScale = field(default_factory=lambda: SplitScale(episodes=20))
    eval: SplitScale = field(default_factory=lambda: SplitScale(episodes=4))
    test: SplitScale = field(default_factory=lambda: SplitScale(episodes=4))
    test_far: SplitScale = field(default_factory=lambda: SplitScale(episodes=4))

    @classmethod
    def of(cls, name: str, train: tuple[int, int], others: tuple[int, int]) -> "DatasetScale":
        """A custom scale: (people, episodes) for train and for each of eval/test/test_far (tests, studies)."""
        rest = SplitScale(*others)
        return cls(name=name, train=SplitScale(*train), eval=rest, test=rest, test_far=rest)


SCALES = {
    "quick": DatasetScale(),
    "paper": DatasetScale(
        name="paper",
        train=SplitScale(episodes=1000),
        eval=SplitScale(episodes=20),
        test=SplitScale(episodes=20),
        test_far=SplitScale(episodes=20),
    ),
}

#: The most transitions one dataset may hold (about 70 bytes each on disk for ``large``); beyond this a typo
#: in a scale would fill the disk rather than make a useful dataset.
MAX_TRANSITIONS = 2_000_000_000


def resolve_scale(scale: str | DatasetScale) -> DatasetScale:
    if isinstance(scale, DatasetScale):
        return scale
    if scale not in SCALES:
        raise PresetError(f"scale: expected one of {sorted(SCALES)}, got {scale!r}")
    return SCALES[scale]


def split_counts(preset: Preset, scale: DatasetScale) -> dict[str, dict[str, int]]:
    """Validated (preferences, episodes, steps) per split; raises before any work on a bad scale."""
    counts, total = {}, 0
    for split in SPLITS:
        s: SplitScale = getattr(scale, split)
        available = preset.population.split_size(split)
        prefs = available if s.preferences is None else s.preferences
        for name, value in (("preferences", prefs), ("episodes", s.episodes)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise PresetError(f"scale.{split}.{name}: expected a positive integer, got {value!r}")
        if prefs > available:
            raise PresetError(
                f"scale.{split}.preferences: the preset's {split} split has {available} people, asked for {prefs}"
            )
        steps = prefs * s.episodes * preset.horizon
        counts[split] = {"preferences": prefs, "episodes": s.episodes, "transitions": steps}
        total += steps
    if total > MAX_TRANSITIONS:
        raise PresetError(f"scale: {total} transitions exceed the limit of {MAX_TRANSITIONS}")
    return counts


def expected_manifest(preset: str | Preset, scale: str | DatasetScale, seed: int) -> dict:
    """The manifest fields a dataset of this config holds: every preset field (sigma included), scale, seed,
    counts. Pretraining and generation refuse a dataset whose manifest differs, naming the field."""
    preset, scale = load_preset(preset), resolve_scale(scale)
    fields = {"preset": preset.to_dict(), "scale": scale.name, "seed": seed, "counts": split_counts(preset, scale)}
    return json.loads(json.dumps(fields))  # as the manifest stores them (tuples are lists)


def _manifest(expected: dict, files: dict) -> dict:
    return {"format_version": FORMAT_VERSION, **expected, "files": files, "versions": package_versions()}


def _existing(out_dir: Path, expected: dict) -> bool:
    """True when ``out_dir`` holds a complete dataset of this config; refuses one of another config."""
    if not out_dir.exists():
        return False
    if (out_dir / MANIFEST).is_file():
        check_manifest(read_manifest(out_dir), out_dir, expected, existing=True)
        load_dataset(out_dir, expected=expected)  # every file checked: reused data are this config's data
        return True
    if any(out_dir.iterdir()):
        raise DatasetError(
            f"out_dir: {out_dir} already holds something else (files but no {MANIFEST}); "
            "choose another out_dir or remove it yourself"
        )
    return False


#: How long a run waits for another live run generating the same dataset (the jobs of a sweep share it), then
#: reuses it; a paper-scale ``large`` dataset takes well under this.
GENERATION_WAIT_S = 4 * 3600


def generate_dataset(
    preset: str | Preset,
    scale: str | DatasetScale,
    seed: int,
    out_dir: str | Path,
    chunk_size: int = 8192,
    device: str | torch.device = "cpu",
    progress: bool = True,
    wait_s: float = GENERATION_WAIT_S,
) -> Path:
    """Write the demonstration dataset of ``preset`` at ``scale`` to ``out_dir`` and return it.

    An existing dataset with the same config is reused as it is; one with another config is refused, naming the
    differing field. Writing holds ``out_dir``'s lock (:mod:`blrhac_rl.locks`: a second run waits for the first,
    up to ``wait_s`` seconds, then reuses its dataset), first
    removes the temp folders of killed runs, and goes into a temporary sibling directory renamed into place at
    the end, so ``out_dir`` only ever holds a complete dataset. Same seed and config give byte-identical data
    files.
    """
    preset = load_preset(preset)
    scale = resolve_scale(scale)
    checks.integer(seed, "seed", low=0)
    checks.positive_int(chunk_size, "chunk_size")
    expected = expected_manifest(preset, scale, seed)
    counts = expected["counts"]
    out_dir = check_out_dir(out_dir)
    if _existing(out_dir, expected):  # a complete dataset is immutable: reading it needs no lock
        return out_dir
    with hold_out_dir(out_dir, wait=wait_s):
        if _existing(out_dir, expected):  # another run finished it while we waited for the lock
            return out_dir
        if out_dir.exists():
            out_dir.rmdir()
        clean_stale_temps(out_dir)
        tmp = temp_dir_for(out_dir)
        try:
            population = make_population(preset, seed)
            total = sum(c["transitions"] for c in counts.values())
            with progress_bar(progress, total=total, unit="step", unit_scale=True, desc=f"generate {preset.name}") as bar:
                for split in SPLITS:
                    _write_split(preset, population, split, counts[split], seed, tmp / split, chunk_size, device, bar)
            write_manifest(tmp, _manifest(expected, file_hashes(tmp)))
            finalize(tmp, out_dir)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return out_dir


def _write_split(preset, population, split, counts, seed, path: Path, chunk_size, device, bar) -> None:
    """Fill one split; each batch covers a block of people x a block of their episodes.

    Episodes of one person are independent given theta, so a split with few people (train: 1000) still fills
    a wide batch by running several of each person's episodes side by side.
    """
    prefs, episodes, n = counts["preferences"], counts["episodes"], preset.horizon
    people = population[split]
    TensorDict(
        {keys.THETA: people.theta[:prefs].contiguous(), keys.MODE_ID: people.mode_id[:prefs].contiguous()},
        batch_size=[prefs],
    ).memmap(str(path / "preferences"))
    store = empty_split(preset, prefs, episodes, path / "transitions")
    people_per_batch = min(prefs, chunk_size)
    episodes_per_batch = max(1, min(episodes, chunk_size // people_per_batch))
    env = None
    for p0 in range(0, prefs, people_per_batch):
        p1 = min(p0 + people_per_batch, prefs)
        for e0 in range(0, episodes, episodes_per_batch):
            e1 = min(e0 + episodes_per_batch, episodes)
            batch = (p1 - p0) * (e1 - e0)
            if env is None or env.batch_size[0] != batch:
                env = SurfaceRearrangementEnv(
                    preset, batch_size=batch, seed=derive_seed(seed, "generate", split, p0, e0),
                    split=split, population=population, device=device,
                )
                expert = ExpertPolicy(env)
            else:
                env.set_seed(derive_seed(seed, "generate", split, p0, e0))
            ids = torch.arange(p0, p1, device=env.device).repeat_interleave(e1 - e0)
            episode = torch.arange(e0, e1, device=env.device).repeat(p1 - p0)
            block = _play_episodes(env, expert, ids, episode, people.mode_id.to(env.device)[ids])
            store[p0:p1, e0:e1] = block.reshape(p1 - p0, e1 - e0, n)
            bar.update(batch * n)


def _play_episodes(env, expert, ids, episode, mode) -> TensorDict:
    """One episode per batch element with the expert acting, as a [B, N] block in the on-disk dtypes.

    Each step is encoded into the compact block as it comes, instead of stacking N full-width steps first.
    """
    b, n = env.batch_size[0], env.preset.horizon
    shapes = {keys.RACK: (env.preset.num_places,), keys.REMAINING: (env.preset.num_objects,)}
    block = TensorDict(
        {key: torch.empty((b, n, *shapes.get(key, ())), dtype=dtype) for key, dtype in TRANSITION_DTYPES.items()},
        batch_size=[b, n],
    )
    block.get(keys.PREFERENCE_ID).copy_(ids.unsqueeze(1).expand(b, n))
    block.get(keys.MODE_ID).copy_(mode.unsqueeze(1).expand(b, n))
    block.get(keys.EPISODE_ID).copy_(episode.unsqueeze(1).expand(b, n))

    def record(t, td):
        for key in (keys.OBJECT, keys.ACTION, keys.RACK, keys.REMAINING, keys.STEP_INDEX):
            block.get(key)[:, t] = td.get(key)
        block.get(keys.CORRECTION)[:, t] = td.get(("next", keys.CORRECTION))
        block.get(keys.REWARD)[:, t] = td.get(("next", keys.REWARD)).squeeze(-1)

    run_episode(env, expert, TensorDict({keys.PREFERENCE_ID: ids}, batch_size=env.batch_size), on_step=record)
    return block
