"""History windows from a live interaction, in exactly the format :func:`history_windows` reads from disk.

An agent running next to a person (simulated or real) keeps the last K steps per batch element here and asks
for the model input of the current decision; the pretrained psi cannot tell a live window from a stored one.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from .. import keys


class LiveHistory:
    """Rolling buffers of the last ``history - 1`` completed steps of B people, oldest first."""

    def __init__(self, batch_size: int, history: int, num_objects: int, num_locations: int, device="cpu"):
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

    def new_episode(self) -> None:
        """The same people start another episode (their past stays visible across episodes)."""
        self.episode += 1

    def _current(self, obs: TensorDictBase, correction: torch.Tensor) -> TensorDict:
        return TensorDict(
            {
                keys.OBJECT: obs[keys.OBJECT].long(),
                keys.CORRECTION: correction.long(),
                keys.RACK: obs[keys.RACK].long(),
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
        now = self._current(obs, torch.full((self.batch_size,), -1, dtype=torch.long, device=self.device))
        hist = torch.cat([self.steps, now.unsqueeze(1)], dim=1)
        rack = obs[keys.RACK].long()
        return TensorDict(
            {
                keys.OBJECT: obs[keys.OBJECT].long(),
                keys.ACTION_MASK: rack == 0,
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
        return {**self._fields, "episode": self.episode}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`'s output, refusing a field of another dtype or shape (named)."""
        fields = {key: torch.as_tensor(state[key], device=self.device) for key in (*self._fields, "episode")}
        for key, value in fields.items():
            want = self.episode if key == "episode" else self._fields[key]
            if value.shape != want.shape:
                raise ValueError(f"history.{key}: expected shape {tuple(want.shape)}, got {tuple(value.shape)}")
            fields[key] = value.to(want.dtype)
        self.episode = fields.pop("episode").clone()
        self._fields = {k: v.clone() for k, v in fields.items()}

    def record(self, obs: TensorDictBase, correction: torch.Tensor) -> None:
        """Append the step just completed: the observation it was decided on and the person's correction."""
        if self.history == 1:
            return
        now = {
            keys.OBJECT: obs[keys.OBJECT], keys.CORRECTION: correction, keys.RACK: obs[keys.RACK],
            keys.REMAINING: obs[keys.REMAINING], keys.STEP_INDEX: obs[keys.STEP_INDEX], keys.EPISODE_ID: self.episode,
            keys.VALID: torch.ones(self.batch_size, dtype=torch.bool, device=self.device),
        }
        # new tensors, as before: a state_dict() handed out earlier keeps its values
        self._fields = {
            key: torch.cat([old[:, 1:], now[key].to(self.device, old.dtype).unsqueeze(1)], dim=1)
            for key, old in self._fields.items()
        }
