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
        self.steps = TensorDict(
            {
                keys.OBJECT: torch.full((b, k), -1, dtype=torch.long),
                keys.CORRECTION: torch.full((b, k), -1, dtype=torch.long),
                keys.RACK: torch.zeros((b, k, num_locations), dtype=torch.long),
                keys.REMAINING: torch.zeros((b, k, num_objects), dtype=torch.long),
                keys.STEP_INDEX: torch.zeros((b, k), dtype=torch.long),
                keys.EPISODE_ID: torch.zeros((b, k), dtype=torch.long),
                keys.VALID: torch.zeros((b, k), dtype=torch.bool),
            },
            batch_size=[b, k],
            device=self.device,
        )
        self.episode = torch.zeros((b,), dtype=torch.long, device=self.device)

    def clear(self, mask: torch.Tensor | None = None) -> None:
        """Forget the past of the people where ``mask`` is true (all by default): a new person."""
        mask = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if mask is None else mask
        self.steps[keys.VALID][mask] = False
        self.steps[keys.OBJECT][mask] = -1
        self.steps[keys.CORRECTION][mask] = -1
        self.steps[keys.RACK][mask] = 0
        self.steps[keys.REMAINING][mask] = 0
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
        return {**{key: value for key, value in self.steps.items()}, "episode": self.episode}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict`'s output, refusing a field of another dtype or shape (named)."""
        fields = {key: torch.as_tensor(state[key], device=self.device) for key in (*self.steps.keys(), "episode")}
        for key, value in fields.items():
            want = self.episode if key == "episode" else self.steps.get(key)
            if value.shape != want.shape:
                raise ValueError(f"history.{key}: expected shape {tuple(want.shape)}, got {tuple(value.shape)}")
            fields[key] = value.to(want.dtype)
        self.episode = fields.pop("episode").clone()
        self.steps = TensorDict({k: v.clone() for k, v in fields.items()}, batch_size=self.steps.batch_size, device=self.device)

    def record(self, obs: TensorDictBase, correction: torch.Tensor) -> None:
        """Append the step just completed: the observation it was decided on and the person's correction."""
        if self.history == 1:
            return
        obs = obs.to(self.device)
        step = self._current(obs, correction.to(self.device))
        self.steps = torch.cat([self.steps[:, 1:], step.unsqueeze(1)], dim=1)
