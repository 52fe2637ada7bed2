"""The preference population and its train/eval/test/test_far splits, one builder per ``population.kind``.

* ``modes`` (the paper's): M mode centres in [-1, 1]^{O x L}; individuals are centre + sigma * N(0, I); the
  mode farthest from the others is held out as ``test_far``.
* ``housekeep``: people built from the Housekeep human rankings (:mod:`blrhac_rl.housekeep`). Each object's 10
  annotations are cut into the splits (each annotation in one split; ``test_far`` takes minority ones), and a
  person of a split takes, for each object, one annotation of that split at random: theta[o, l] is that
  annotation's utility of location l (the correct places in its order, then misplaced, then implausible).
  Index j of an annotation is not one person across objects in any sense a person model could use (the
  report's section "Real preferences" measures it), so people are independent across objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .housekeep import HousekeepDataError, RankUtility, allocate_annotations, first_choices, load_annotations, room_ranks
from .presets import POPULATION_KINDS, SPLITS, Preset, PresetError, load_preset
from .seeding import generator


@dataclass(frozen=True)
class Split:
    """The preferences of one split: ``theta`` (P, O, L) and the ``mode_id`` (P,) each was drawn from (0 for
    every housekeep person: there are no modes); ``annotation`` (P, O), for housekeep people, the annotation
    index each person took for each object."""

    name: str
    theta: torch.Tensor
    mode_id: torch.Tensor
    annotation: torch.Tensor | None = None

    def __len__(self) -> int:
        return self.theta.shape[0]


@dataclass(frozen=True)
class Population:
    """The splits of one preset and seed, and what made them.

    ``modes``: the M ``centres``; the one with the largest mean distance to the others is the held-out *far* mode
    (``test_far``), the other (*near*) modes feed train/eval/test. ``housekeep``: no centres (None); ``majority``
    (O, L) is the per-object majority choice of the train annotations as a theta (first-choice counts, ties broken
    by the mean train utility): the best a person-blind policy can do; ``pools`` the annotation indices (O, n)
    each split's people draw from.
    """

    preset: Preset
    seed: int
    centres: torch.Tensor | None
    far_mode: int | None
    near_modes: tuple[int, ...]
    splits: dict[str, Split]
    majority: torch.Tensor | None = None
    pools: dict[str, np.ndarray] | None = None

    def __getitem__(self, split: str) -> Split:
        if split not in self.splits:
            raise PresetError(f"split: expected one of {list(SPLITS)}, got {split!r}")
        return self.splits[split]

    @property
    def mean_theta(self) -> torch.Tensor:
        """The mean train preference: the best single fixed theta a population-level agent could use."""
        return self.splits["train"].theta.mean(0)


def far_mode_index(centres: torch.Tensor) -> int:
    """The mode whose mean Frobenius distance to the other modes is largest."""
    flat = centres.flatten(1).double()
    dist = torch.cdist(flat, flat)
    mean_dist = dist.sum(1) / (len(flat) - 1)
    return int(mean_dist.argmax())


def make_population(preset: str | Preset, seed: int) -> Population:
    """Draw the whole population of ``preset`` from ``seed`` (same seed, same population)."""
    preset = load_preset(preset)
    return _BUILDERS[preset.population.kind](preset, seed)


def _modes_population(preset: Preset, seed: int) -> Population:
    cfg = preset.population
    shape = (preset.num_objects, preset.num_locations)
    centres = torch.rand((cfg.num_modes, *shape), generator=generator(seed, "population", "centres")) * 2 - 1
    far = far_mode_index(centres)
    near = tuple(m for m in range(cfg.num_modes) if m != far)
    splits = {}
    for split in SPLITS:
        size = cfg.split_size(split)
        if split == "test_far":
            mode_id = torch.full((size,), far, dtype=torch.int64)
        else:
            mode_id = torch.tensor(near, dtype=torch.int64).repeat(size // len(near) + 1)[:size]
        noise = torch.randn((size, *shape), generator=generator(seed, "population", split))
        theta = centres[mode_id] + cfg.sigma * noise
        if not torch.isfinite(theta).all():
            raise PresetError(
                f"population.sigma: expected a value that keeps every theta finite in float32, got {cfg.sigma!r}"
            )
        splits[split] = Split(split, theta, mode_id)
    return Population(preset, seed, centres, far, near, splits)


def _housekeep_population(preset: Preset, seed: int) -> Population:
    cfg = preset.population
    ranks = room_ranks(load_annotations(), cfg.room, preset.object_names, preset.location_names)  # (O, J, L)
    lacking = [preset.object_names[o] for o in np.flatnonzero(~(ranks > 0).any(-1).all(1))]
    if lacking:
        raise PresetError(f"preset {preset.name!r}: object_names: {lacking} have annotations with no correct place "
                          f"among location_names; every person needs one")
    counts = {"eval": cfg.eval_annotations, "test": cfg.test_annotations, "test_far": cfg.far_annotations}
    try:
        pools = allocate_annotations(ranks, counts, generator(seed, "population", "annotations"), preset.object_names)
    except HousekeepDataError as err:
        raise PresetError(f"preset {preset.name!r}: {err}") from None
    utility = torch.as_tensor(RankUtility()(ranks), dtype=torch.float32)  # (O, J, L)
    objects = torch.arange(preset.num_objects)
    splits = {}
    for split in SPLITS:
        pool = torch.as_tensor(pools[split])  # (O, n)
        size = cfg.split_size(split)
        pick = torch.randint(pool.shape[1], (size, preset.num_objects), generator=generator(seed, "population", split))
        annotation = pool[objects, pick]  # (P, O)
        theta = utility[objects, annotation]  # (P, O, L)
        splits[split] = Split(split, theta, torch.zeros(size, dtype=torch.int64), annotation)
    train = torch.as_tensor(pools["train"])
    first = torch.as_tensor(first_choices(ranks))[objects[:, None], train]  # (O, n)
    votes = torch.zeros((preset.num_objects, preset.num_locations)).scatter_add_(1, first, torch.ones(first.shape))
    mean = utility[objects[:, None], train].mean(1)
    tie_break = (mean - mean.amin(1, keepdim=True)) / (mean.amax(1, keepdim=True) - mean.amin(1, keepdim=True) + 1e-6)
    return Population(preset, seed, None, None, (), splits, majority=votes + 0.5 * tie_break, pools=pools)


_BUILDERS = {"modes": _modes_population, "housekeep": _housekeep_population}
assert tuple(_BUILDERS) == POPULATION_KINDS
