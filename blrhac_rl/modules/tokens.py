"""The tokeniser phi: one shared vocabulary and the per-step embedding of (state, a_h, a_c).

Vocabulary (paper Sec. "Zero-Shot Coordination", implementation details: one embedding space of 208 tokens, 0-7
special, 8-107 locations, 108-207 objects). Here the sizes are derived from the preset instead of fixed::

    0 .. 7                  special tokens (PAD, EMPTY, MASK, LAST, PLACED, 3 reserved)
    8 .. 8 + L - 1          location l            -> Vocabulary.location(l)
    8 + L .. 8 + L + O - 1  object type o         -> Vocabulary.object(o)

so ``small`` (5 x 5) has 18 tokens and ``kitchen`` (12 objects, 8 locations) 28.

:class:`StepEmbedding` embeds every history step with ONE ``nn.Embedding`` over this vocabulary and concatenates
``[phi_s(s), phi_h(a_h), phi_r(a_c)]`` (paper Fig. 2) into a step feature of size ``3 * token_dim``:

* ``phi_h(a_h)`` = E[object(a_h)]; ``phi_r(a_c)`` = E[location(a_c)], or E[MASK] at the current step, whose
  correction is what the model must predict (``correction == -1`` on a valid step).
* ``phi_s(s)``, the state (rack + remaining instances), is a *bound* bag of the rack plus a bag of what is left::

      phi_s(s) = 1/sqrt(S) * sum_c E[location(l_c)] * E[content(c)]  +  sum_o r_o E[object(o)] / max(1, sum_o r_o)

  over the rack's S cells c (one per place; cell c belongs to location l_c, :class:`~blrhac_rl.presets.Places`;
  S = L and l_c = c with capacity 1), with ``content(c)`` = object(o) when the cell holds type o, else EMPTY,
  ``*`` elementwise and r the remaining counts. The elementwise product binds each location to what is in it,
  so the feature tells *which* locations are vacant (where the person could have put a_h: the informative part
  of a correction) and what sits where, at O(S * token_dim) cost and no parameters beyond the shared table. The
  plain alternative ``mean_l (E[location(l)] + E[content(l)])`` is cheaper by nothing and is blind to the
  layout: its location half is the same constant for every state and its content half only counts objects, so
  two racks with the same objects in different places (different vacant sets) embed identically.

  A location of capacity 3 holding a and b contributes E[location(l)] * (E[object(a)] + E[object(b)] + E[EMPTY]):
  what it holds, bound to it, and one EMPTY per free place, so psi sees both its contents and how full it is
  (whether it can take a_h); the order the objects arrived in does not matter (a sum).
* Left padding (``valid`` False) embeds as the PAD row, which is zero (``padding_idx``) and gets no gradient,
  so a padded step is an all-zero feature whatever the padded fields hold.

No step-index embedding: the step within the episode is the number of filled places, which phi_s already
encodes; the transformer backbone adds a learned position embedding over the K window positions.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .. import checks
from ..presets import Places, places_of

PAD = 0  #: left padding of a history window (and of anything absent)
EMPTY = 1  #: a vacant location's content
MASK = 2  #: the unknown correction a_c of the current step (what the model predicts)
LAST = 3  #: reserved: marks the current step
PLACED = 4  #: reserved: an already placed instance
NUM_SPECIAL = 8  #: special tokens 0..7 (5..7 reserved), as in the paper


class Vocabulary:
    """Token ids of the shared phi vocabulary for O object types and L locations (see the module doc); ``places``
    (the preset's, None: one per location) says which location each rack cell belongs to."""

    def __init__(self, num_objects: int, num_locations: int, places: Places | None = None):
        self.num_objects = checks.positive_int(num_objects, "num_objects")
        self.num_locations = checks.positive_int(num_locations, "num_locations")
        self.places = places_of((1,) * self.num_locations) if places is None else places
        if self.places.num_locations != self.num_locations:
            raise ValueError(f"places: expected the places of {self.num_locations} locations, got {self.places}")
        self.location_offset = NUM_SPECIAL
        self.object_offset = NUM_SPECIAL + self.num_locations

    @property
    def num_cells(self) -> int:
        """S, the rack's cells (one per place)."""
        return self.places.size

    @property
    def size(self) -> int:
        """Number of tokens: 8 special + L locations + O objects."""
        return NUM_SPECIAL + self.num_locations + self.num_objects

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        cells = "" if self.places.single else f", capacity={list(self.places.capacity)}"
        return f"Vocabulary(num_objects={self.num_objects}, num_locations={self.num_locations}{cells}, size={self.size})"

    def location(self, loc: torch.Tensor | int) -> torch.Tensor:
        """Token of location ``loc`` (any shape, values in [0, L)); negative values map to PAD."""
        loc = torch.as_tensor(loc)
        return torch.where(loc >= 0, loc + self.location_offset, torch.full_like(loc, PAD))

    def object(self, obj: torch.Tensor | int) -> torch.Tensor:
        """Token of object type ``obj`` (any shape, values in [0, O)); negative values map to PAD."""
        obj = torch.as_tensor(obj)
        return torch.where(obj >= 0, obj + self.object_offset, torch.full_like(obj, PAD))

    def content(self, rack: torch.Tensor) -> torch.Tensor:
        """Token of what each rack cell holds (rack: 0 = empty, o + 1 = type o) -> EMPTY or object(o)."""
        return torch.where(rack > 0, rack - 1 + self.object_offset, torch.full_like(rack, EMPTY))

    def correction(self, corr: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Token of a_c: location(a_c); MASK where a_c = -1 on a valid step (the current one); PAD on padding."""
        known = torch.where(corr >= 0, corr + self.location_offset, torch.full_like(corr, MASK))
        return torch.where(valid, known, torch.full_like(corr, PAD))

    def step_tokens(self, obj: torch.Tensor, corr: torch.Tensor, rack: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """The raw tokens of every history step (..., K) -> (..., K, S + 2): what each rack cell holds, a_h and
        a_c (the authors' model input: one token per cell and action, read one-hot); all PAD on padding."""
        tokens = torch.cat([self.content(rack), self.object(obj).unsqueeze(-1), self.correction(corr, valid).unsqueeze(-1)], -1)
        return torch.where(valid.unsqueeze(-1), tokens, torch.full_like(tokens, PAD))


class StepEmbedding(nn.Module):
    """phi: per-step features ``[phi_s(state), phi_h(a_h), phi_r(a_c)]`` from one shared embedding table.

    Args:
        vocab: the :class:`Vocabulary` (or a ``(num_objects, num_locations)`` pair).
        token_dim: width of each of the three parts; the step feature has ``out_dim = 3 * token_dim``.

    ``fused`` (default) sums phi_s's bound bag with ``embedding_bag``; ``fused = False`` gathers the S rows and
    sums them, which ``torch.func.vmap`` batches (``embedding_bag`` and its backward have no batching rule, so
    under vmap PyTorch would loop over the batch, one call per person: 9% of the Online Transformer's time).
    """

    fused = True

    def __init__(self, vocab: Vocabulary | tuple[int, int], token_dim: int):
        super().__init__()
        self.vocab = vocab if isinstance(vocab, Vocabulary) else Vocabulary(*vocab)
        self.token_dim = checks.positive_int(token_dim, "token_dim")
        self.embedding = nn.Embedding(self.vocab.size, self.token_dim, padding_idx=PAD)
        # the location token of every rack cell (S,): location l once per place
        self.register_buffer("location_tokens", self.vocab.location(self.vocab.places.location), persistent=False)
        self.register_buffer(
            "object_tokens", self.vocab.object(torch.arange(self.vocab.num_objects)), persistent=False
        )

    @property
    def out_dim(self) -> int:
        return 3 * self.token_dim

    def state(self, rack: torch.Tensor, remaining: torch.Tensor) -> torch.Tensor:
        """phi_s: rack (..., S) and remaining (..., O) -> (..., token_dim); see the module doc."""
        emb = self.embedding
        bound = self.bound_bag(rack) / math.sqrt(self.vocab.num_cells)
        counts = remaining.to(bound.dtype)
        left = counts @ emb(self.object_tokens) / counts.sum(-1, keepdim=True).clamp_min(1.0)
        return bound + left

    def bound_bag(self, rack: torch.Tensor) -> torch.Tensor:
        """sum_c E[location(l_c)] * E[content(c)] for rack (..., S) -> (..., token_dim).

        The products of every (cell, token) pair form a small (S * vocab, token_dim) table, and the sum is
        one ``embedding_bag`` over it: the same numbers as the explicit product without its (..., S, token_dim)
        intermediate, which at the authors' size (batch 640 x K 50 x L 25 x 256) is 0.8 GB per copy."""
        weight = self.embedding.weight
        table = (weight[self.location_tokens].unsqueeze(1) * weight.unsqueeze(0)).flatten(0, 1)
        offsets = torch.arange(self.vocab.num_cells, device=rack.device) * self.vocab.size
        index = self.vocab.content(rack) + offsets
        if not self.fused:
            return table[index].sum(-2)
        return F.embedding_bag(index.reshape(-1, rack.shape[-1]), table, mode="sum").view(*rack.shape[:-1], -1)

    def action(self, obj: torch.Tensor) -> torch.Tensor:
        """phi_h: object types (...) -> (..., token_dim) (PAD for negative entries)."""
        return self.embedding(self.vocab.object(obj))

    def current(self, obj: torch.Tensor, rack: torch.Tensor, remaining: torch.Tensor) -> torch.Tensor:
        """``[phi_s(s), phi_h(a_h)]`` of the current decision: (B,), (B, S), (B, O) -> (B, 2 * token_dim)."""
        return torch.cat([self.state(rack, remaining), self.action(obj)], dim=-1)

    def forward(
        self,
        obj: torch.Tensor,
        correction: torch.Tensor,
        rack: torch.Tensor,
        remaining: torch.Tensor,
        valid: torch.Tensor,
    ) -> torch.Tensor:
        """History (B, K) of a_h, a_c, rack (B, K, S), remaining (B, K, O), valid -> (B, K, 3 * token_dim)."""
        parts = torch.cat(
            [
                self.state(rack, remaining),
                self.action(obj),
                self.embedding(self.vocab.correction(correction, valid)),
            ],
            dim=-1,
        )
        return parts * valid.unsqueeze(-1).to(parts.dtype)
