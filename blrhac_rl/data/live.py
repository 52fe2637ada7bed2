"""History windows from a live interaction, in exactly the format :func:`history_windows` reads from disk.

An agent running next to a person (simulated or real) keeps the last K steps per batch element here and asks
for the model input of the current decision; the pretrained psi cannot tell a live window from a stored one.
That holds for a psi trained on the authors' rack too (``ModelConfig.rack = "first_sequence"``): given the
split's first sequence, the windows show the rack :func:`~blrhac_rl.data.dataset.first_sequence_rack` writes,
and the vacancy mask still reads the true one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from .. import keys


class LiveHistory:
    """Rolling buffers of the last ``history - 1`` completed steps of B people, oldest first.

    ``first_sequence``: the locations of a split's first sequence, by step (person 0, episode 0's corrections,
    the split's horizon long). Given, psi is shown the authors' rack (issue 16, fact 8): at step t the object
    this episode placed at each step s < t, in the cell ``first_sequence[s]``; None (ours): the true rack.
    """

    def __init__(
        self, batch_size: int, history: int, num_objects: int, num_locations: int, device="cpu", first_sequence=None
    ):
        if history < 1:
            raise ValueError(f"history: expected K >= 1, got {history}")
        self.batch_size, self.history = batch_size, history
        self.num_objects, self.num_locations = num_objects, num_locations
        self.device = torch.device(device)
        b, k = batch_size, history - 1
        # plain tensors, not a TensorDict: record() runs after every correction, and rebuilding a TensorDict
        # there cost more than the rest of a served step; the steps property assembles one when read
        self._fields = {
            keys.OBJECT: torch.full((b, k), -1, dtype=torch.long, device=self.device),
            keys.CORRECTION: torch.full((b, k), -1, dtype=torch.long, device=self.device),
            keys.RACK: torch.zeros((b, k, num_locations), dtype=torch.long, device=self.device),
            keys.REMAINING: torch.zeros((b, k, num_objects), dtype=torch.long, device=self.device),
            keys.STEP_INDEX: torch.zeros((b, k), dtype=torch.long, device=self.device),
            keys.EPISODE_ID: torch.zeros((b, k), dtype=torch.long, device=self.device),
            keys.VALID: torch.zeros((b, k), dtype=torch.bool, device=self.device),
        }
        self.episode = torch.zeros((b,), dtype=torch.long, device=self.device)
        self.first_sequence = None if first_sequence is None else _locations(first_sequence, num_locations, self.device)
        if self.first_sequence is not None:  # this episode's objects by step, -1 where not placed yet
            self._placed = torch.full((b, len(self.first_sequence)), -1, dtype=torch.long, device=self.device)

    @property
    def steps(self) -> TensorDict:
        """The buffered steps (B, K - 1), oldest first, as a TensorDict sharing the buffers' storage."""
        return TensorDict(dict(self._fields), batch_size=[self.batch_size, self.history - 1], device=self.device)

    def clear(self, mask: torch.Tensor | None = None) -> None:
        """Forget the past of the people where ``mask`` is true (all by default): a new person."""
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask
        self._fields[keys.VALID][mask] = False
        self._fields[keys.OBJECT][mask] = -1
        self._fields[keys.CORRECTION][mask] = -1
        self._fields[keys.RACK][mask] = 0
        self._fields[keys.REMAINING][mask] = 0
        self.episode[mask] = 0
        if self.first_sequence is not None:
            self._placed[mask] = -1

    def new_episode(self) -> None:
        """The same people start another episode (their past stays visible across episodes)."""
        self.episode += 1
        if self.first_sequence is not None:
            self._placed.fill_(-1)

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
        return TensorDict(
            {
                keys.OBJECT: obs[keys.OBJECT].long(),
                keys.ACTION_MASK: obs[keys.RACK] == 0,  # vacancy: the true rack, whatever psi is shown
                keys.RACK: rack,
                keys.REMAINING: obs[keys.REMAINING].long(),
                keys.STEP_INDEX: obs[keys.STEP_INDEX].long(),
                keys.EPISODE_ID: self.episode.clone(),
                keys.HISTORY: hist,
            },
            batch_size=[self.batch_size],
            device=self.device,
        )

    def state_dict(self) -> dict[str, torch.Tensor]:
        """The buffered steps (one tensor per field, (B, K - 1, ...)) and the episode counter (B,)."""
        placed = {} if self.first_sequence is None else {"placed": self._placed}
        return {**self._fields, "episode": self.episode, **placed}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`'s output, refusing a field of another dtype or shape (named)."""
        placed = () if self.first_sequence is None else ("placed",)
        fields = {key: torch.as_tensor(state[key], device=self.device) for key in (*self._fields, "episode", *placed)}
        for key, value in fields.items():
            want = {"episode": self.episode, "placed": getattr(self, "_placed", None)}.get(key, self._fields.get(key))
            if value.shape != want.shape:
                raise ValueError(f"history.{key}: expected shape {tuple(want.shape)}, got {tuple(value.shape)}")
            fields[key] = value.to(want.dtype)
        self.episode = fields.pop("episode").clone()
        if placed:
            self._placed = fields.pop("placed").clone()
        self._fields = {k: v.clone() for k, v in fields.items()}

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
        # new tensors, as before: a state_dict() handed out earlier keeps its values
        self._fields = {
            key: torch.cat([old[:, 1:], now[key].to(self.device, old.dtype).unsqueeze(1)], dim=1)
            for key, old in self._fields.items()
        }


def _locations(first_sequence, num_locations: int, device) -> torch.Tensor:
    """``first_sequence`` as a 1-D long tensor of distinct locations in ``[0, num_locations)``, or a ValueError."""
    first = torch.as_tensor(first_sequence, device=device)
    if first.dim() != 1 or not len(first) or first.is_floating_point() or first.dtype == torch.bool:
        raise ValueError(f"first_sequence: expected a 1-D integer tensor of locations, got shape {tuple(first.shape)} {first.dtype}")
    first = first.long()
    if int(first.min()) < 0 or int(first.max()) >= num_locations or len(first.unique()) != len(first):
        raise ValueError(f"first_sequence: expected distinct locations in [0, {num_locations}), got {first.tolist()}")
    return first
