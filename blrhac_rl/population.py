"""The simulated preference population: mode centres, individuals and the train/eval/test/test_far splits."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .presets import SPLITS, Preset, PresetError, load_preset
from .seeding import generator


@dataclass(frozen=True)
class Split:
    """The preferences of one split: ``theta`` (P, O, L) and the ``mode_id`` (P,) each was drawn from."""

    name: str
    theta: torch.Tensor
    mode_id: torch.Tensor

    def __len__(self) -> int:
        return self.theta.shape[0]


@dataclass(frozen=True)
class Population:
    """M mode centres in [-1, 1]^{O x L}; individuals are centre + sigma * N(0, I).

    The mode with the largest mean distance to the others is the held-out *far* mode (``test_far``); the other
    modes are *near* and feed train/eval/test.
    """

    preset: Preset
    seed: int
    centres: torch.Tensor
    far_mode: int
    near_modes: tuple[int, ...]
    splits: dict[str, Split]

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
