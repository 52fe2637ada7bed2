"""History windows from a live interaction, in exactly the format :func:`history_windows` reads from disk.

An agent running next to a person (simulated or real) keeps the last K steps per batch element here and asks
for the model input of the current decision; the pretrained psi cannot tell a live window from a stored one.
That holds for a psi trained on the authors' rack too (``ModelConfig.rack = "first_sequence"``): given the
split's first sequence, the windows show the rack :func:`~blrhac_rl.data.dataset.first_sequence_rack` writes,
and the vacancy mask still reads the true one. And for a psi trained with the authors' first-step padding
(``ModelConfig.history_padding = "first_step"``): its windows stay in the episode, padded with the episode's
first step, so at an episode's first decision they hold that decision's correction, which a live window can
only have if the caller knows it before the agent acts (``leaked_label``: the simulated person's, drawn with
the object; never a real person's).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from .. import keys
from ..presets import Places, places_of
from .dataset import PADDINGS, RACK_CAPACITY


class LiveHistory:
    """Rolling buffers of the last ``history - 1`` completed steps of B people, oldest first.

    ``first_sequence``: the locations of a split's first sequence, by step (person 0, episode 0's corrections,
    the split's horizon long). Given, psi is shown the authors' rack (issue 16, fact 8): at step t the object
    this episode placed at each step s < t, in the cell ``first_sequence[s]``; None (ours): the true rack.

    ``padding`` (:data:`~blrhac_rl.data.dataset.PADDINGS`): ``left_pad`` (ours: the window reaches into the
    person's earlier episodes, PAD steps before their first); ``first_step`` (the authors', issue 16 fact 1): the
    window stops at the episode's start and its earlier positions are copies of the episode's first step. Before
    that step is recorded, the copies are the current step with its correction, read from the observation's
    ``leaked_label`` (:attr:`needs_label`).

    ``places``: the preset's :class:`~blrhac_rl.presets.Places` (None: one per location): the rack has one cell
    per place, and the vacancy mask counts free places.
    """

    def __init__(
        self, batch_size: int, history: int, num_objects: int, num_locations: int, device="cpu", first_sequence=None,
        padding: str = "left_pad", places: Places | None = None,
    ):
        if history < 1:
            raise ValueError(f"history: expected K >= 1, got {history}")
        if padding not in PADDINGS:
            raise ValueError(f"padding: expected one of {list(PADDINGS)}, got {padding!r}")
        self.places = places_of((1,) * num_locations) if places is None else places
        if self.places.num_locations != num_locations:
            raise ValueError(f"places: expected the places of {num_locations} locations, got {self.places}")
        if first_sequence is not None and not self.places.single:
            raise ValueError(RACK_CAPACITY)
        self.padding = padding
        self.batch_size, self.history = batch_size, history
        self.num_objects, self.num_locations = num_objects, num_locations
        self.device = torch.device(device)
        b, k = batch_size, history - 1
        # plain tensors, not a TensorDict: record() runs after every correction, and rebuilding a TensorDict
        # there cost more than the rest of a served step; the steps property assembles one when read
        self._fields = {
            keys.OBJECT: torch.full((b, k), -1, dtype=torch.long, device=self.device),
            keys.CORRECTION: torch.full((b, k), -1, dtype=torch.long, device=self.device),
            keys.RACK: torch.zeros((b, k, self.places.size), dtype=torch.long, device=self.device),
            keys.REMAINING: torch.zeros((b, k, num_objects), dtype=torch.long, device=self.device),
            keys.STEP_INDEX: torch.zeros((b, k), dtype=torch.long, device=self.device),
            keys.EPISODE_ID: torch.zeros((b, k), dtype=torch.long, device=self.device),
            keys.VALID: torch.zeros((b, k), dtype=torch.bool, device=self.device),
        }
        self.episode = torch.zeros((b,), dtype=torch.long, device=self.device)
        self.first_sequence = None if first_sequence is None else _locations(first_sequence, num_locations, self.device)
        if self.first_sequence is not None:  # this episode's objects by step, -1 where not placed yet
            self._placed = torch.full((b, len(self.first_sequence)), -1, dtype=torch.long, device=self.device)
        if padding == "first_step":  # this episode's first step, once recorded: what pads the window
            self._first = {key: torch.zeros((b, *v.shape[2:]), dtype=v.dtype, device=self.device) for key, v in self._fields.items()}
            self._has_first = torch.zeros((b,), dtype=torch.bool, device=self.device)

    @property
    def needs_label(self) -> bool:
        """Whether :meth:`window` reads ``leaked_label`` at an episode's first decision (the authors' padding)."""
        return self.padding == "first_step" and self.history > 1

    @property
    def steps(self) -> TensorDict:
        """The buffered steps (B, K - 1), oldest first, as a TensorDict sharing the buffers' storage."""
        return TensorDict(dict(self._fields), batch_size=[self.batch_size, self.history - 1], device=self.device)

    def clear(self, mask: torch.Tensor | None = None) -> None:
        """Forget the past of the people where ``mask`` is true (all by default): a new person."""
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask
        self._forget(mask)
        self.episode[mask] = 0
        if self.first_sequence is not None:
            self._placed[mask] = -1

    def _forget(self, mask: torch.Tensor) -> None:
        self._fields[keys.VALID][mask] = False
        self._fields[keys.OBJECT][mask] = -1
        self._fields[keys.CORRECTION][mask] = -1
        self._fields[keys.RACK][mask] = 0
        self._fields[keys.REMAINING][mask] = 0
        if self.padding == "first_step":
            self._has_first[mask] = False

    def new_episode(self) -> None:
        """The same people start another episode: their past stays visible across episodes (ours), or the
        window starts again from the episode's first step (the authors' padding)."""
        self.episode += 1
        if self.first_sequence is not None:
            self._placed.fill_(-1)
        if self.padding == "first_step":
            self._forget(torch.ones(self.batch_size, dtype=torch.bool, device=self.device))

    def shown_rack(self, obs: TensorDictBase) -> torch.Tensor:
        """The rack psi is shown at the decision of ``obs``: the true one, or the authors' (``first_sequence``)."""
        rack = obs[keys.RACK].long()
        if self.first_sequence is None:
            return rack
        objects = (self._placed + 1).clamp(min=0)  # this episode's steps s < t so far; 0 where none yet
        return torch.zeros_like(rack).scatter_(1, self.first_sequence.expand_as(objects), objects)

    def _current(self, obs: TensorDictBase, correction: torch.Tensor, rack: torch.Tensor) -> TensorDict:
        return TensorDict(
            {
                keys.OBJECT: obs[keys.OBJECT].long(),
                keys.CORRECTION: correction.long(),
                keys.RACK: rack,
                keys.REMAINING: obs[keys.REMAINING].long(),
                keys.STEP_INDEX: obs[keys.STEP_INDEX].long(),
                keys.EPISODE_ID: self.episode.clone(),
                keys.VALID: torch.ones(self.batch_size, dtype=torch.bool, device=self.device),
            },
            batch_size=[self.batch_size],
            device=self.device,
        )

    def window(self, obs: TensorDictBase) -> TensorDict:
        """The model input of the current decision, from the env observation ``obs`` (B,)."""
        obs = obs.to(self.device)
        rack = self.shown_rack(obs)
        now = self._current(obs, torch.full((self.batch_size,), -1, dtype=torch.long, device=self.device), rack)
        hist = torch.cat([self.steps, now.unsqueeze(1)], dim=1)
        if self.needs_label:
            hist = self._pad_with_first(hist, obs, rack)
        return TensorDict(
            {
                keys.OBJECT: obs[keys.OBJECT].long(),
                keys.ACTION_MASK: self.places.vacant(obs[keys.RACK]),  # vacancy: the true rack, whatever psi is shown
                keys.RACK: rack,
                keys.REMAINING: obs[keys.REMAINING].long(),
                keys.STEP_INDEX: obs[keys.STEP_INDEX].long(),
                keys.EPISODE_ID: self.episode.clone(),
                keys.HISTORY: hist,
            },
            batch_size=[self.batch_size],
            device=self.device,
        )

    def _pad_with_first(self, hist: TensorDict, obs: TensorDictBase, rack: torch.Tensor) -> TensorDict:
        """``hist`` with its positions before the episode's start filled with the episode's first step, as
        :func:`~blrhac_rl.data.dataset.gather_windows` pads the authors' windows (``first_step``)."""
        first = self._first
        if not bool(self._has_first.all()):  # an episode's first decision: its copies are the step itself
            label = obs.get(keys.LEAKED_LABEL, None)
            if label is None:
                raise ValueError(
                    f"{keys.LEAKED_LABEL}: psi was trained with the authors' first-step padding (history_padding="
                    "first_step), whose window of an episode's first decision holds that decision's correction; the "
                    "observation must carry it (the simulated person's pending correction; a real person's is not "
                    "known before the agent acts)"
                )
            now = self._current(obs, label.to(self.device), rack)
            has = self._has_first
            first = {key: _where_rows(has, v, now[key].to(v.dtype)) for key, v in first.items()}
        pad = ~hist[keys.VALID]
        for key, value in first.items():
            row = value.unsqueeze(1).expand_as(hist[key])
            hist[key] = torch.where(pad.view(*pad.shape, *[1] * (row.dim() - 2)), row, hist[key])
        return hist

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The buffered steps (one tensor per field, (B, K - 1, ...)), the episode counter (B,), and what the
        authors' rack and padding keep of this episode (``placed``; ``first_<field>``, ``has_first``)."""
        extra = {} if self.first_sequence is None else {"placed": self._placed}
        if self.padding == "first_step":
            extra.update({f"first_{key}": value for key, value in self._first.items()}, has_first=self._has_first)
        return {**self._fields, "episode": self.episode, **extra}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`'s output, refusing a field of another dtype or shape (named)."""
        values = {}
        for key, want in self.state_dict().items():
            value = torch.as_tensor(state[key], device=self.device)
            if value.shape != want.shape:
                raise ValueError(f"history.{key}: expected shape {tuple(want.shape)}, got {tuple(value.shape)}")
            values[key] = value.to(want.dtype).clone()
        self.episode = values.pop("episode")
        if self.first_sequence is not None:
            self._placed = values.pop("placed")
        if self.padding == "first_step":
            self._has_first = values.pop("has_first")
            self._first = {key: values.pop(f"first_{key}") for key in self._fields}
        self._fields = values

    def record(self, obs: TensorDictBase, correction: torch.Tensor) -> None:
        """Append the step just completed: the observation it was decided on and the person's correction."""
        rack = self.shown_rack(obs)
        if self.first_sequence is not None:
            step = obs[keys.STEP_INDEX].long().clamp(max=len(self.first_sequence) - 1)
            rows = torch.arange(self.batch_size, device=self.device)
            self._placed[rows, step] = obs[keys.OBJECT].long().to(self.device)
        if self.history == 1:
            return
        now = {
            keys.OBJECT: obs[keys.OBJECT], keys.CORRECTION: correction, keys.RACK: rack,
            keys.REMAINING: obs[keys.REMAINING], keys.STEP_INDEX: obs[keys.STEP_INDEX], keys.EPISODE_ID: self.episode,
            keys.VALID: torch.ones(self.batch_size, dtype=torch.bool, device=self.device),
        }
        if self.padding == "first_step" and not bool(self._has_first.all()):
            new = ~self._has_first
            for key, old in self._first.items():
                self._first[key] = _where_rows(new, now[key].to(self.device, old.dtype), old)
            self._has_first = torch.ones_like(self._has_first)
        # new tensors, as before: a state_dict() handed out earlier keeps its values
        self._fields = {
            key: torch.cat([old[:, 1:], now[key].to(self.device, old.dtype).unsqueeze(1)], dim=1)
            for key, old in self._fields.items()
        }


def _where_rows(rows: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a`` in the batch rows where ``rows`` (B,) is true, else ``b``, whatever their trailing dims."""
    return torch.where(rows.view(-1, *[1] * (a.dim() - 1)), a, b)


def _locations(first_sequence, num_locations: int, device) -> torch.Tensor:
    """``first_sequence`` as a 1-D long tensor of distinct locations in ``[0, num_locations)``, or a ValueError."""
    first = torch.as_tensor(first_sequence, device=device)
    if first.dim() != 1 or not len(first) or first.is_floating_point() or first.dtype == torch.bool:
        raise ValueError(f"first_sequence: expected a 1-D integer tensor of locations, got shape {tuple(first.shape)} {first.dtype}")
    first = first.long()
    if int(first.min()) < 0 or int(first.max()) >= num_locations or len(first.unique()) != len(first):
        raise ValueError(f"first_sequence: expected distinct locations in [0, {num_locations}), got {first.tolist()}")
    return first
