"""The simulated person: which object they pick next and where they want it.

Two implementations of one behaviour:

* :class:`BatchedPerson` runs B people at once in torch, for the TorchRL env and dataset generation.
* :func:`reference_choice` is the readable one-person rule the Gymnasium env uses; tests check the two agree.

Semantics (fixed; the knobs are in :class:`~blrhac_rl.presets.PersonConfig`):

* A location is vacant while it has a free place (its capacity, :attr:`~blrhac_rl.presets.Preset.capacity`,
  not yet used up: 1 in the paper's presets); the person only ever chooses vacant locations.
* ``pick="greedy"``: the person takes the remaining (object instance, vacant location) pair of highest reward
  theta[o, l]; the object is a_h, the location a_c. With ``temperature > 0`` the pair is sampled with
  probability proportional to exp(theta[o, l] / temperature) instead.
* ``pick="uniform"``: a uniformly random remaining instance, then its best vacant location (or a Boltzmann
  sample of it when ``temperature > 0``).
* Ties are broken uniformly at random: each person gets a random strict order of the O x L pairs that refines
  theta's order (:func:`rank_pairs`), drawn when the person is first met, so equal rewards are taken in a random
  (but, for one person, consistent) order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .presets import PersonConfig


def rank_pairs(theta: torch.Tensor, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
    """A strict best-to-worst order of each person's O x L pairs that refines theta's order, ties at random.

    Returns ``key`` (B, L, O), every pair's rank (L * O = best, 1 = worst; int16 when it fits), and ``order``
    (B, L * O) int32, the flat pair index ``l * O + o`` at every position of the best-first list. Both are
    location-major, the layout :class:`BatchedPerson` updates.
    """
    b, o, l = theta.shape
    flat = theta.transpose(1, 2).reshape(b, l * o)
    shuffle = torch.rand(flat.shape, generator=generator, device=theta.device).argsort(dim=1)
    shuffled = flat.gather(1, shuffle)
    order = shuffle.gather(1, shuffled.argsort(dim=1, stable=True, descending=True))
    dtype = torch.int16 if l * o < 2**15 else torch.int32
    key = torch.empty((b, l * o), dtype=dtype, device=theta.device)
    key.scatter_(1, order, torch.arange(l * o, 0, -1, dtype=dtype, device=theta.device).expand(b, -1))
    return key.view(b, l, o), order.to(torch.int32)


def draw_objects(
    batch: int, num_objects: int, horizon: int, replacement: bool, generator: torch.Generator | None
) -> torch.Tensor:
    """The N object instances (types) of B episodes, shape (B, N)."""
    if replacement:
        return torch.randint(num_objects, (batch, horizon), generator=generator)
    return torch.rand((batch, num_objects), generator=generator).argsort(dim=1)[:, :horizon]


@dataclass
class BatchedPerson:
    """B simulated people acting in B episodes; all state is tensors of leading size B.

    ``key`` holds every pair's rank (O * L = best) and 0 for pairs that became impossible (location full or
    type used up); it is location-major so filling a location clears one contiguous row. Ranks are distinct,
    so the greedy pick is a plain max (a SIMD reduction, several times faster than argmax) and one lookup in
    the best-first ``order``.
    """

    config: PersonConfig
    theta: torch.Tensor  #: (B, O, L) true preferences
    counts: torch.Tensor  #: (B, O) remaining instances per type
    vacant: torch.Tensor  #: (B, L) vacant locations (a free place left)
    order: torch.Tensor  #: (B, L * O) best-first flat pair indices l * O + o (see :func:`rank_pairs`); shared
    key: torch.Tensor  #: (B, L, O) rank of each still-possible pair, 0 once impossible
    free: torch.Tensor | None = None  #: (B, L) free places per location; None: capacity 1 everywhere (free = vacant)

    @classmethod
    def start(
        cls,
        config: PersonConfig,
        theta: torch.Tensor,
        objects: torch.Tensor,
        ranks: tuple[torch.Tensor, torch.Tensor],
        capacity: torch.Tensor | None = None,
    ) -> "BatchedPerson":
        """People starting an episode with instances ``objects`` (B, N); ``ranks`` from :func:`rank_pairs`;
        ``capacity`` (L,) the places of each location (None: one each)."""
        b, o, l = theta.shape
        counts = torch.zeros((b, o), dtype=torch.int64, device=theta.device)
        counts.scatter_add_(1, objects, torch.ones_like(objects))
        vacant = torch.ones((b, l), dtype=torch.bool, device=theta.device)
        free = None
        if capacity is not None and bool((capacity != 1).any()):
            free = capacity.to(theta.device, torch.int64).expand(b, l).clone()
        key, order = ranks
        key = key.masked_fill((counts == 0).unsqueeze(1), 0)
        return cls(config, theta, counts, vacant, order, key, free)

    @property
    def free_places(self) -> torch.Tensor:
        """Free places per location (B, L) int64."""
        return self.vacant.long() if self.free is None else self.free

    def rows(self, rows: torch.Tensor) -> "BatchedPerson":
        """The people at ``rows`` alone, as a new person (their state copied)."""
        return BatchedPerson(
            self.config, self.theta[rows], self.counts[rows], self.vacant[rows], self.order[rows], self.key[rows],
            None if self.free is None else self.free[rows],
        )

    def assign(self, rows: torch.Tensor, other: "BatchedPerson") -> None:
        """Replace the people at ``rows`` by the people of ``other`` (a partial reset)."""
        self.order = self.order.clone()
        for name in ("theta", "counts", "vacant", "order", "key", "free"):
            if getattr(self, name) is not None:
                getattr(self, name)[rows] = getattr(other, name)

    def choose(self, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The person's next (a_h, a_c) for every episode, shape (B,) each. Does not change the state."""
        b, o, l = self.theta.shape
        t = self.config.temperature
        if self.config.pick == "greedy":
            if t == 0:
                best = self.key.view(b, l * o).amax(dim=1)
                flat = self.order.gather(1, (l * o - best.long()).unsqueeze(1)).squeeze(1).long()
            else:
                scores = self.theta.transpose(1, 2) / t + _gumbel((b, l, o), generator, self.theta.device)
                flat = scores.masked_fill(self.key == 0, -torch.inf).reshape(b, l * o).argmax(dim=1)
            return flat % o, flat // o
        obj = torch.multinomial(self.counts.float(), 1, generator=generator).squeeze(1)
        rows = torch.arange(b, device=self.theta.device)
        if t == 0:
            loc = self.key[rows, :, obj].argmax(dim=1)
        else:
            scores = self.theta[rows, obj] / t + _gumbel((b, l), generator, self.theta.device)
            loc = scores.masked_fill(~self.vacant, -torch.inf).argmax(dim=1)
        return obj, loc

    def place(self, obj: torch.Tensor, loc: torch.Tensor) -> None:
        """Object ``obj`` ends at ``loc`` in every episode: one of its places is taken (the location fills when
        it was the last), one instance is used up."""
        b, l, o = self.key.shape
        rows = torch.arange(b, device=self.theta.device)
        cell = rows * l + loc
        if self.free is not None:
            free = self.free.view(-1)
            free.index_add_(0, cell, torch.full_like(cell, -1))
            cell = cell[free[cell] == 0]  # the locations that just filled
        self.vacant.view(-1).index_fill_(0, cell, False)
        self.key.view(b * l, o).index_fill_(0, cell, 0)
        count_cell = rows * o + obj
        counts = self.counts.view(-1)
        counts.index_add_(0, count_cell, torch.full_like(count_cell, -1))
        used_up = (counts[count_cell] == 0).nonzero().squeeze(1)
        if len(used_up):
            self.key[used_up, :, obj[used_up]] = 0


def _gumbel(shape, generator, device) -> torch.Tensor:
    u = torch.rand(shape, generator=generator, device=device).clamp_(min=1e-20)
    return -torch.log(-torch.log(u))


def reference_choice(
    config: PersonConfig,
    theta: np.ndarray,
    remaining: np.ndarray,
    vacant: np.ndarray,
    rng: np.random.Generator,
) -> tuple[int, int]:
    """One person's next (a_h, a_c), written for reading rather than speed.

    ``remaining[o]`` counts the instances of type o still to place; ``vacant[l]`` says location l has a free place.
    """
    objects = [o for o in range(len(remaining)) if remaining[o] > 0]
    locations = [l for l in range(len(vacant)) if vacant[l]]

    def best(candidates: list[tuple[int, int]]) -> tuple[int, int]:
        if config.temperature > 0:
            logits = np.array([theta[o, l] for o, l in candidates]) / config.temperature
            probs = np.exp(logits - logits.max())
            return candidates[rng.choice(len(candidates), p=probs / probs.sum())]
        top = max(theta[o, l] for o, l in candidates)
        ties = [pair for pair in candidates if theta[pair] == top]
        return ties[rng.integers(len(ties))]

    if config.pick == "greedy":
        return best([(o, l) for o in objects for l in locations])
    weights = np.array([remaining[o] for o in objects], dtype=float)
    obj = objects[rng.choice(len(objects), p=weights / weights.sum())]
    return best([(obj, l) for l in locations])
